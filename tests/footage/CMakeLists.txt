file(GLOB _footage_test_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
handrig_add_test(test_footage
  SOURCES ${_footage_test_sources}
  DEPS handrig_capture)
