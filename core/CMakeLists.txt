handrig_add_library(handrig_core
  SOURCES error.cc log.cc camera.cc skeleton.cc npy.cc catalog.cc progress.cc cli.cc catalog_tool.cc
  DEPS Eigen3::Eigen spdlog::spdlog fmt::fmt nlohmann_json::nlohmann_json CLI11::CLI11 Threads::Threads
  PRIVATE_DEPS SQLite::SQLite3 PkgConfig::LIBZIP)
