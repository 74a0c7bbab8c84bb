handrig_add_test(test_core
  SOURCES test_camera.cc test_skeleton.cc test_npy.cc test_catalog.cc test_catalog_tool.cc test_catalog_annotation.cc test_catalog_runs.cc test_catalog_network_fs.cc test_catalog_postgres.cc test_hardening_helpers.cc
  DEPS handrig_core SQLite::SQLite3)

# The catalogue tests tagged [backends] again on PostgreSQL: pg_virtualenv starts a throwaway server (initdb as the
# postgres user when run as root; -t: in a temporary folder, never /etc/postgresql), sets PG* for it, runs the tests and removes the server.
find_program(PG_VIRTUALENV pg_virtualenv REQUIRED)
add_test(NAME test_core_postgresql
  COMMAND ${PG_VIRTUALENV} -t env HANDRIG_TEST_BACKEND=postgresql $<TARGET_FILE:test_core> "[backends],[postgres]")
set_tests_properties(test_core_postgresql PROPERTIES TIMEOUT 600 LABELS "test_core;postgresql" RESOURCE_LOCK postgresql
  ENVIRONMENT "HANDRIG_BUILD_DIR=${PROJECT_BINARY_DIR};HANDRIG_SOURCE_DIR=${PROJECT_SOURCE_DIR}")
