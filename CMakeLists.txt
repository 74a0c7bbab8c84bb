cmake_minimum_required(VERSION 3.25)
project(handrig VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "" FORCE)
endif()

option(HANDRIG_WERROR "Treat warnings as errors" OFF)
# libFuzzer targets (fuzz/, clang only, e.g. scripts/fuzz): the parsers' libraries are built with
# -fsanitize=fuzzer-no-link,address,undefined and only they and the fuzz targets are built.
option(HANDRIG_FUZZ "Build the libFuzzer targets in fuzz/ instead of the apps and tests" OFF)
if(HANDRIG_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "HANDRIG_FUZZ needs clang (cmake -DCMAKE_CXX_COMPILER=clang++-14 -DCMAKE_C_COMPILER=clang-14)")
  endif()
  # -O1 and line tables only: the instrumented build compiles in a fraction of the time of -O2 -g.
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined
                      -fno-omit-frame-pointer -O1 -gline-tables-only)
  add_link_options(-fsanitize=address,undefined)
endif()

find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM)
  set(CMAKE_C_COMPILER_LAUNCHER ${CCACHE_PROGRAM})
  set(CMAKE_CXX_COMPILER_LAUNCHER ${CCACHE_PROGRAM})
endif()

list(APPEND CMAKE_MODULE_PATH ${CMAKE_CURRENT_SOURCE_DIR}/cmake)
include(HandrigHelpers)

# Dependencies (Debian 12 packages, installed by scripts/setup).
find_package(Threads REQUIRED)
find_package(PkgConfig REQUIRED)
find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(SQLite3 REQUIRED)
find_package(spdlog REQUIRED)
find_package(fmt REQUIRED)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(CLI11 REQUIRED)
find_package(tomlplusplus REQUIRED)
# libzip via pkg-config: Debian 12's libzip CMake config needs the zipcmp tools installed.
pkg_check_modules(LIBZIP REQUIRED IMPORTED_TARGET libzip)
pkg_check_modules(LIBPQ REQUIRED IMPORTED_TARGET libpq)
# OpenCV YAML calibration files are read with libyaml (libyaml-dev): calibration/opencv_yaml.h says why.
pkg_check_modules(LIBYAML REQUIRED IMPORTED_TARGET yaml-0.1)
find_package(TBB REQUIRED)
# DeepLabCut's .h5 detections (libhdf5-dev, the C++ API).
find_package(HDF5 REQUIRED COMPONENTS C CXX)
find_package(Ceres REQUIRED)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs calib3d objdetect videoio)
find_package(Catch2 2 REQUIRED)
find_package(benchmark QUIET)

# The fuzz build compiles the parsers it fuzzes (and what they need) itself, nothing else.
if(HANDRIG_FUZZ)
  add_subdirectory(fuzz)
  return()
endif()

enable_testing()
add_custom_target(handrig_apps)  # every executable; tests depend on it

# Layers, bottom-up (docs/architecture.md). A module links only to those beneath it.
add_subdirectory(core)
foreach(module capture calibration triangulation fitting annotator generation)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${module}/CMakeLists.txt)
    add_subdirectory(${module})
  endif()
endforeach()
add_subdirectory(apps)
add_subdirectory(tests)
