# Every class of bad input ends in exit 1 naming the file and the problem (test_refusals.cc), and deterministic
# mutations of the sample inputs never end in exit 2, a signal or a hang (test_mutation.cc).
handrig_add_test(test_hardening
  SOURCES test_refusals.cc test_honest_refusals.cc test_mutation.cc test_fuzz_findings.cc hardening_fixture.cc ${PROJECT_SOURCE_DIR}/fuzz/samples.cc
  DEPS handrig_fitting handrig_triangulation handrig_calibration handrig_capture SQLite::SQLite3)
