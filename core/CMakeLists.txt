# Every .cc in core/ belongs to handrig_core.
file(GLOB _core_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
handrig_add_library(handrig_core
  SOURCES ${_core_sources}
  DEPS Eigen3::Eigen spdlog::spdlog fmt::fmt nlohmann_json::nlohmann_json CLI11::CLI11 Threads::Threads
  PRIVATE_DEPS SQLite::SQLite3 PkgConfig::LIBZIP PkgConfig::LIBPQ)
