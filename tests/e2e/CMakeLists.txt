# The whole pipeline on the sample session into a PostgreSQL catalogue: every executable on a postgresql:// URI,
# against a throwaway server pg_virtualenv starts and removes (tests/e2e/pipeline.sh).
find_program(PG_VIRTUALENV pg_virtualenv REQUIRED)
add_test(NAME pipeline_postgresql
  COMMAND ${PG_VIRTUALENV} -t sh -c "createdb demo && ${CMAKE_CURRENT_SOURCE_DIR}/pipeline.sh ${PROJECT_BINARY_DIR}/bin ${CMAKE_CURRENT_BINARY_DIR}/pipeline_postgresql postgresql:///demo"
  WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
set_tests_properties(pipeline_postgresql PROPERTIES TIMEOUT 900 LABELS "e2e;postgresql" RESOURCE_LOCK postgresql)
