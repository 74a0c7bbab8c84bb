# Fitting: the hand model fitted to triangulated joints (Ceres), with the full-mesh reference.
file(GLOB _fitting_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
handrig_add_library(handrig_fitting
  SOURCES ${_fitting_sources}
  DEPS handrig_core Ceres::ceres TBB::tbb)
