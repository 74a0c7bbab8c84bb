# libFuzzer targets (cmake -DHANDRIG_FUZZ=ON with clang; scripts/fuzz builds and runs them in build-fuzz/).
# One instrumented library of the parsers and what they need (not the stages, solvers or renderers), so the
# sanitizer build stays small; the fuzz targets and the seed-corpus maker link it.
set(_src ${PROJECT_SOURCE_DIR})
pkg_check_modules(ARAVIS REQUIRED IMPORTED_TARGET aravis-0.8)
pkg_check_modules(LIBAV REQUIRED IMPORTED_TARGET libavformat libavcodec libavutil libswscale)
pkg_check_modules(LIBCAMERA REQUIRED IMPORTED_TARGET libcamera)
pkg_check_modules(ZMQ REQUIRED IMPORTED_TARGET libzmq)
add_library(handrig_fuzz_parsers STATIC
  samples.cc
  ${_src}/core/error.cc ${_src}/core/safe_text.cc ${_src}/core/paths.cc ${_src}/core/number.cc ${_src}/core/npy.cc
  ${_src}/core/log.cc ${_src}/core/camera.cc ${_src}/core/skeleton.cc ${_src}/core/catalog.cc
  ${_src}/core/catalog_annotation.cc ${_src}/core/catalog_fits.cc ${_src}/core/catalog_import.cc
  ${_src}/core/catalog_runs.cc ${_src}/core/catalog_storage.cc ${_src}/core/machine.cc ${_src}/core/stop_signals.cc
  ${_src}/core/catalog_keypoints.cc ${_src}/core/catalog_sessions.cc ${_src}/core/catalog_triangulation.cc
  ${_src}/core/catalog_postgres.cc
  ${_src}/triangulation/keypoint_formats.cc ${_src}/triangulation/json_scan.cc
  ${_src}/calibration/formats.cc ${_src}/calibration/lens_model.cc ${_src}/calibration/opencv_yaml.cc)
target_include_directories(handrig_fuzz_parsers BEFORE PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/compat)
target_include_directories(handrig_fuzz_parsers PUBLIC ${_src})
target_include_directories(handrig_fuzz_parsers SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
target_link_libraries(handrig_fuzz_parsers PUBLIC
  Eigen3::Eigen spdlog::spdlog fmt::fmt nlohmann_json::nlohmann_json CLI11::CLI11 Threads::Threads
  SQLite::SQLite3 PkgConfig::LIBZIP PkgConfig::LIBPQ PkgConfig::LIBYAML ${OpenCV_LIBS} tomlplusplus::tomlplusplus)
handrig_target_defaults(handrig_fuzz_parsers)

# The rig config reader checks cameras with CameraSettings::Check (frame_source.cc), whose file opens every
# backend: only fuzz_rig_config links these.
add_library(handrig_fuzz_capture STATIC
  ${_src}/capture/record/rig_config.cc ${_src}/capture/frame_source.cc ${_src}/capture/aravis_source.cc
  ${_src}/capture/v4l2_source.cc ${_src}/capture/libcamera_source.cc ${_src}/capture/replay_source.cc
  ${_src}/capture/session_layout.cc ${_src}/capture/video_io.cc ${_src}/capture/buffer_book.cc
  ${_src}/capture/record/node_protocol.cc)
target_link_libraries(handrig_fuzz_capture PUBLIC handrig_fuzz_parsers PkgConfig::ARAVIS PkgConfig::LIBAV
  PkgConfig::LIBCAMERA PkgConfig::ZMQ tomlplusplus::tomlplusplus)
target_compile_definitions(handrig_fuzz_capture PRIVATE HANDRIG_VERSION="${PROJECT_VERSION}")
handrig_target_defaults(handrig_fuzz_capture)
# The node's message handler and the recorder it drives (fuzz_node_messages replaces recording and cameras).
add_library(handrig_fuzz_node STATIC ${_src}/capture/record/node.cc ${_src}/capture/record/recorder.cc)
target_link_libraries(handrig_fuzz_node PUBLIC handrig_fuzz_capture)
handrig_target_defaults(handrig_fuzz_node)

add_executable(make_corpus make_corpus.cc)
target_link_libraries(make_corpus PRIVATE handrig_fuzz_parsers)
handrig_target_defaults(make_corpus)

set(_fuzz_targets)
foreach(target fuzz_detection_json fuzz_detection_csv fuzz_calibration fuzz_rig_config fuzz_npy fuzz_catalog_blobs
    fuzz_node_messages)
  add_executable(${target} ${target}.cc)
  target_link_libraries(${target} PRIVATE handrig_fuzz_parsers)
  if(target STREQUAL "fuzz_rig_config")
    target_link_libraries(${target} PRIVATE handrig_fuzz_capture)
  endif()
  if(target STREQUAL "fuzz_node_messages")
    target_link_libraries(${target} PRIVATE handrig_fuzz_node)
  endif()
  target_link_options(${target} PRIVATE -fsanitize=fuzzer)
  handrig_target_defaults(${target})
  list(APPEND _fuzz_targets ${target})
endforeach()
add_custom_target(handrig_fuzz DEPENDS ${_fuzz_targets} make_corpus)
