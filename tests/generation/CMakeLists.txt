handrig_add_test(test_generation
  SOURCES
    ${CMAKE_CURRENT_SOURCE_DIR}/test_representation.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/test_model.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/test_generate_stage.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/test_metrics.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/test_feature_extractor.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/test_eval.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/test_checks.cc
  DEPS handrig_generation handrig_synth)
