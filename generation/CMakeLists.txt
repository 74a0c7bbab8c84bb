# Generation: the two-hand motion diffusion generator (libtorch only here).
# GLOBAL: the executables and tests in other folders link the imported torch targets too.
find_package(Torch REQUIRED GLOBAL)
handrig_add_library(handrig_generation
  SOURCES
    ${CMAKE_CURRENT_SOURCE_DIR}/representation.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/dataset.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/model.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/generator.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/train.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/generate_stage.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/metrics.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/feature_extractor.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/eval_stage.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/limits.cc
  DEPS handrig_core handrig_capture ${TORCH_LIBRARIES}
  PRIVATE_DEPS PkgConfig::LIBZIP)
# Torch's headers are system headers for our warning flags.
target_include_directories(handrig_generation SYSTEM PUBLIC ${TORCH_INCLUDE_DIRS})
target_compile_definitions(handrig_generation PRIVATE HANDRIG_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
