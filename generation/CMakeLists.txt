# Generation: the two-hand motion diffusion generator (libtorch only here).
find_package(Torch REQUIRED)
handrig_add_library(handrig_generation
  SOURCES
    ${CMAKE_CURRENT_SOURCE_DIR}/representation.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/dataset.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/model.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/metrics.cc
    ${CMAKE_CURRENT_SOURCE_DIR}/feature_extractor.cc
  DEPS handrig_core handrig_capture ${TORCH_LIBRARIES})
# Torch's config adds its own flags; its headers are system headers for our warning flags.
target_include_directories(handrig_generation SYSTEM PUBLIC ${TORCH_INCLUDE_DIRS})
