file(GLOB _sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.cc)
find_package(Qt6 REQUIRED COMPONENTS Test)
handrig_add_test(test_annotator
  SOURCES ${_sources}
  DEPS handrig_annotator Qt6::Test SQLite::SQLite3)
