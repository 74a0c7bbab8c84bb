include(Catch)

add_library(handrig_test_main STATIC test_main.cc test_util.cc)
target_link_libraries(handrig_test_main PUBLIC Catch2::Catch2 handrig_core)
target_include_directories(handrig_test_main PUBLIC ${PROJECT_SOURCE_DIR})
handrig_target_defaults(handrig_test_main)

foreach(module core capture calibration triangulation fitting annotator generation e2e)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${module}/CMakeLists.txt)
    add_subdirectory(${module})
  endif()
endforeach()
add_subdirectory(bench)
