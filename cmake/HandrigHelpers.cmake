# Helper macros shared by every module.

# Compiler flags for handrig's own targets: warnings on, Qt keywords off.
function(handrig_target_defaults target)
  target_compile_features(${target} PUBLIC cxx_std_20)
  target_compile_definitions(${target} PUBLIC QT_NO_KEYWORDS)
  target_compile_options(${target} PRIVATE -Wall -Wextra -Wpedantic -Wno-sign-compare)
  if(HANDRIG_WERROR)
    target_compile_options(${target} PRIVATE -Werror)
  endif()
endfunction()

# handrig_add_library(NAME SOURCES ... DEPS ...)
function(handrig_add_library name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS;PRIVATE_DEPS" ${ARGN})
  add_library(${name} STATIC ${ARG_SOURCES})
  target_include_directories(${name} PUBLIC ${PROJECT_SOURCE_DIR})
  target_link_libraries(${name} PUBLIC ${ARG_DEPS} PRIVATE ${ARG_PRIVATE_DEPS})
  handrig_target_defaults(${name})
endfunction()

# handrig_add_test(NAME SOURCES ... DEPS ...): a Catch2 test executable registered with CTest.
# Each TEST_CASE becomes its own CTest test so the summary counts behaviours.
function(handrig_add_test name)
  cmake_parse_arguments(ARG "" "TIMEOUT" "SOURCES;DEPS;LABELS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE handrig_test_main ${ARG_DEPS})
  handrig_target_defaults(${name})
  if(NOT ARG_TIMEOUT)
    set(ARG_TIMEOUT 600)
  endif()
  if(NOT ARG_LABELS)
    set(ARG_LABELS ${name})
  endif()
  catch_discover_tests(${name}
    WORKING_DIRECTORY ${PROJECT_SOURCE_DIR}
    PROPERTIES TIMEOUT ${ARG_TIMEOUT} LABELS "${ARG_LABELS}"
               ENVIRONMENT "HANDRIG_BUILD_DIR=${PROJECT_BINARY_DIR};HANDRIG_SOURCE_DIR=${PROJECT_SOURCE_DIR}")
  # Tests that run executables need them built.
  add_dependencies(${name} handrig_apps)
endfunction()

# handrig_add_app(EXE LIBRARY): apps/EXE.cc is a three-line main calling the library's RunX.
function(handrig_add_app exe lib)
  add_executable(${exe} ${PROJECT_SOURCE_DIR}/apps/${exe}.cc)
  target_link_libraries(${exe} PRIVATE ${lib})
  handrig_target_defaults(${exe})
  set_target_properties(${exe} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)
endfunction()
