# Torch's imported targets are local to the directory that finds it.
find_package(Torch REQUIRED)
handrig_add_test(test_generation
  SOURCES
    ${CMAKE_CURRENT_SOURCE_DIR}/test_metrics.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/test_feature_extractor.cc
  DEPS handrig_generation handrig_synth)
