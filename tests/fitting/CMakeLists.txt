file(GLOB _fitting_tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
handrig_add_test(test_fitting
  SOURCES ${_fitting_tests}
  DEPS handrig_fitting Ceres::ceres)
