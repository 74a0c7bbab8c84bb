# handrig_capture: camera sources, sync, writers and the recorder (record/), the virtual rig and
# synthetic footage (synth/), and what both share (this folder).
pkg_check_modules(ARAVIS REQUIRED IMPORTED_TARGET aravis-0.8)
pkg_check_modules(LIBAV REQUIRED IMPORTED_TARGET libavformat libavcodec libavutil libswscale)
file(GLOB _capture_sources CONFIGURE_DEPENDS
  ${CMAKE_CURRENT_SOURCE_DIR}/*.cc ${CMAKE_CURRENT_SOURCE_DIR}/synth/*.cc ${CMAKE_CURRENT_SOURCE_DIR}/record/*.cc)
handrig_add_library(handrig_capture
  SOURCES ${_capture_sources}
  DEPS handrig_core ${OpenCV_LIBS} TBB::tbb tomlplusplus::tomlplusplus
  PRIVATE_DEPS PkgConfig::ARAVIS PkgConfig::LIBAV)
target_include_directories(handrig_capture SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
