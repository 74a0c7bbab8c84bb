file(GLOB _sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.cc)
handrig_add_test(test_triangulation
  SOURCES ${_sources}
  DEPS handrig_triangulation handrig_synth)
