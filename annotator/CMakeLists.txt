# handrig_annotator: the annotation model and the Qt6 widgets (Qt lives only here).
find_package(Qt6 REQUIRED COMPONENTS Core Gui Widgets)
file(GLOB _annotator_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc ${CMAKE_CURRENT_SOURCE_DIR}/*.h)
handrig_add_library(handrig_annotator
  SOURCES ${_annotator_sources}
  DEPS handrig_triangulation handrig_capture Qt6::Core Qt6::Gui Qt6::Widgets)
set_target_properties(handrig_annotator PROPERTIES AUTOMOC ON)
