handrig_add_test(test_core
  SOURCES test_camera.cc test_skeleton.cc test_npy.cc test_catalog.cc test_catalog_tool.cc test_catalog_annotation.cc test_catalog_runs.cc test_catalog_network_fs.cc test_hardening_helpers.cc
  DEPS handrig_core SQLite::SQLite3)
