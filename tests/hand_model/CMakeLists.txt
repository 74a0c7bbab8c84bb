file(GLOB _hand_model_tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
handrig_add_test(test_hand_model
  SOURCES ${_hand_model_tests}
  DEPS handrig_core Ceres::ceres)
