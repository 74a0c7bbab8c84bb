# handrig_capture: camera sources, sync, writers and the recorder (record/) and what the recorder and the
# synthetic rig share (this folder). handrig_synth: the virtual rig and synthetic footage (synth/), a
# separate target so the recorder builds without the renderer (docs/decisions.md).
pkg_check_modules(ARAVIS REQUIRED IMPORTED_TARGET aravis-0.8)
pkg_check_modules(LIBAV REQUIRED IMPORTED_TARGET libavformat libavcodec libavutil libswscale)
# libcamera (Debian 12: 0.0.3) is linked into handrig_capture only, privately: no header of ours includes it.
pkg_check_modules(LIBCAMERA REQUIRED IMPORTED_TARGET libcamera)
# Multi-host recording's messaging (capture/record/node_protocol.h): libzmq3-dev + cppzmq-dev (header only).
pkg_check_modules(ZMQ REQUIRED IMPORTED_TARGET libzmq)
file(GLOB _capture_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc ${CMAKE_CURRENT_SOURCE_DIR}/record/*.cc)
handrig_add_library(handrig_capture
  SOURCES ${_capture_sources}
  DEPS handrig_core ${OpenCV_LIBS} TBB::tbb tomlplusplus::tomlplusplus PkgConfig::ARAVIS PkgConfig::ZMQ
  PRIVATE_DEPS PkgConfig::LIBAV PkgConfig::LIBCAMERA)
target_compile_definitions(handrig_capture PRIVATE HANDRIG_VERSION="${PROJECT_VERSION}")
target_include_directories(handrig_capture SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})

file(GLOB _synth_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/synth/*.cc)
if(_synth_sources)
  handrig_add_library(handrig_synth SOURCES ${_synth_sources} DEPS handrig_capture)
endif()
