# handrig_calibration: board detection, intrinsics, view-graph initialisation, Ceres bundle adjustment,
# calibration files (anipose, Pose2Sim, OpenCV YAML) and the handrig-calibrate stage.
# ChArUco detection lives in OpenCV's contrib module aruco (Debian: libopencv-contrib-dev).
file(GLOB _calibration_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
handrig_add_library(handrig_calibration
  SOURCES ${_calibration_sources}
  DEPS handrig_core ${OpenCV_LIBS} opencv_aruco Ceres::ceres TBB::tbb tomlplusplus::tomlplusplus PkgConfig::LIBYAML)
target_include_directories(handrig_calibration SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
