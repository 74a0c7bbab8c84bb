// What the hardening tests share: a small catalogue made from data-samples/ through the stages themselves
// (three cameras imported from CSV with --create-session, their true calibration imported from an anipose
// file), in-process stage calls, executables run under `timeout`, and file hashes.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include "fuzz/samples.h"
#include "tests/test_util.h"

namespace handrig::test {

// Calls a stage's RunX in-process with `args` (the program name first), logs off.
int InProcess(int (*run)(int, char**), std::vector<std::string> args);

// Runs an executable of build/bin under `timeout 20` with `args` (shell-quoted); output into *output. Returns
// the exit status (124: it hung; -1: a signal).
int Exec(const std::string& exe, const std::vector<std::string>& args, std::string* output = nullptr);

// FNV-1a of the file's bytes (0 when it does not exist).
uint64_t HashFile(const std::filesystem::path& path);

// Three camera CSV files (cam00..cam02, the sample's cam00 and cam17 detections) in `dir`.
void WriteCameraCsvs(const std::filesystem::path& dir);

// A catalogue at `db` with session "hr" (cameras cam00..cam02, 480x270), sequence "take" imported from the
// CSVs, and calibration version 1 (the sample's true cameras). The files it used lie in `dir`.
void MakeCatalogue(const std::filesystem::path& dir, const std::filesystem::path& db);

// The sample with this name from `samples`.
const samples::Sample& Find(const std::vector<samples::Sample>& samples, const std::string& name);

}  // namespace handrig::test
