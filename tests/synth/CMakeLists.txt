# Evaluation against ground truth (core/evaluate) needs only the catalogue; the synthetic rig needs handrig_synth.
# The rig's tests check its ChArUco footage with OpenCV's own detector (aruco, libopencv-contrib-dev).
handrig_add_test(test_evaluate SOURCES test_evaluate.cc DEPS handrig_core)
if(TARGET handrig_synth)
  file(GLOB _synth_test_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_synth_*.cc)
  if(_synth_test_sources)
    handrig_add_test(test_synth SOURCES ${_synth_test_sources} DEPS handrig_synth opencv_aruco)
  endif()
endif()
