include(Catch)

add_library(handrig_test_main STATIC test_main.cc test_util.cc)
target_link_libraries(handrig_test_main PUBLIC Catch2::Catch2 handrig_core)
target_include_directories(handrig_test_main PUBLIC ${PROJECT_SOURCE_DIR})
handrig_target_defaults(handrig_test_main)

# Each folder tests/<name>/ with a CMakeLists.txt holds one module's tests (bench/ holds benchmarks).
file(GLOB _children LIST_DIRECTORIES true ${CMAKE_CURRENT_SOURCE_DIR}/*)
foreach(child ${_children})
  if(IS_DIRECTORY ${child} AND EXISTS ${child}/CMakeLists.txt)
    add_subdirectory(${child})
  endif()
endforeach()
