# handrig_triangulation: keypoint importers, confidence filter, weighted DLT, robust view selection,
# swap test, temporal stage, view scores; the handrig-import and handrig-triangulate stages.
file(GLOB _triangulation_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
handrig_add_library(handrig_triangulation
  SOURCES ${_triangulation_sources}
  DEPS handrig_core TBB::tbb tomlplusplus::tomlplusplus
  PRIVATE_DEPS hdf5::hdf5_cpp hdf5::hdf5)
