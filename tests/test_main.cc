#define CATCH_CONFIG_RUNNER
#include <catch2/catch.hpp>

#include <iostream>

// CTest registers each TEST_CASE by name (catch_discover_tests, at build time). A ';' in a name is CMake's
// list separator: the test is registered as two names that match nothing, and Catch2 runs no test and exits 0
// for each, so the behaviour is never tested. Refused here: discovery then fails the build, naming the test.
int main(int argc, char* argv[]) {
  int bad = 0;
  for (const auto& test : Catch::getRegistryHub().getTestCaseRegistry().getAllTests()) {
    if (test.name.find(';') != std::string::npos) {
      std::cerr << test.lineInfo.file << ":" << test.lineInfo.line << ": test name has a ';', which CTest splits "
                << "into names that run nothing: " << test.name << "\n";
      ++bad;
    }
  }
  if (bad) return 1;
  return Catch::Session().run(argc, argv);
}
