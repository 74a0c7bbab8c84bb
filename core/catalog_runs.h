// Runs that stages write in batches (handrig-import, handrig-triangulate): a run row that is *in progress* from
// the first committed batch until the run is *complete*, so that what a killed, failed or interrupted run left is
// never read as a finished result (schema v3, docs/catalogue.md "Unfinished runs").
#pragma once

#include <cstdint>
#include <functional>
#include <initializer_list>
#include <nlohmann/json.hpp>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "core/catalog.h"

struct sqlite3;

namespace handrig {

enum class RunState { kInProgress, kComplete, kFailed, kInterrupted };
// "in_progress", "complete", "failed", "interrupted": the values of runs.state.
const char* RunStateName(RunState state);

// The state of run `id` (schema v3; a run of an older catalogue is complete). InputError when there is no such run.
RunState StateOfRun(const Catalog& catalog, run_id_t id);

// One run of a stage that commits in batches. Nothing is written until the first batch: Mark() inserts the run
// row (state in_progress) inside that batch's transaction and updates its progress in every later one, so the row
// exists exactly when something of the run is stored and always says what. Complete() ends it; Stop() records why
// it did not complete. A process killed between batches leaves the row in progress, with its pid and host.
class StageRun {
 public:
  // `info`: stage, session, options (started_at: now when empty). `sequences`: the sequences the run rewrites.
  StageRun(Catalog& catalog, RunInfo info, std::vector<SequenceInfo> sequences);
  StageRun(const StageRun&) = delete;
  StageRun& operator=(const StageRun&) = delete;

  // Inside the caller's open write transaction (a Bug otherwise): the run row is inserted (in progress) the first
  // time; `progress` (the stage's own fields: what is committed once this transaction commits) is stored.
  void Mark(const nlohmann::json& progress);
  // State complete, the summary and finished_at, in one transaction (joining the caller's); inserts the row when
  // no batch did. Returns the run's id.
  run_id_t Complete(const nlohmann::json& summary);
  // After a failure or a stop signal, outside any transaction of this run; never throws. Sets the state (failed
  // or interrupted) with `reason`, when a row exists. Returns one sentence for the user saying what the catalogue
  // now holds: nothing of this run, or which frames are of the unfinished run and what to do.
  std::string Stop(RunState state, const std::string& reason);

  std::optional<run_id_t> id() const { return id_; }
  int64_t batches() const { return batches_; }

 private:
  nlohmann::json Progress() const;

  Catalog& catalog_;
  RunInfo info_;
  std::vector<SequenceInfo> sequences_;
  nlohmann::json progress_;
  std::optional<run_id_t> id_;
  int64_t batches_ = 0;
};

// Runs `write` (the stage's batches, each marking `run`). When it throws, the run is marked and the error says
// what the catalogue now holds (StageRun::Stop): a stop signal (Interrupted) is marked interrupted and thrown again
// as Interrupted; an InputError (a full disk, a lock held too long, a bad input met late) is marked failed and
// thrown again as InputError with that sentence appended; any other exception is marked failed, the sentence
// logged, and rethrown as it was. `cleanup` (when given) runs first, before the run is marked (e.g. removing a
// take the failed stage created); the sentence it returns is added to the message.
void WriteRun(StageRun& run, const std::function<void()>& write, const std::function<std::string()>& cleanup = nullptr);

// A sequence whose rows of one stage are partly or wholly of a run that did not complete, with no complete run of
// that stage over the sequence since.
struct UnfinishedRun {
  run_id_t run;
  std::string stage;  // "import", "triangulate"
  RunState state = RunState::kInProgress;
  std::string started_at;
  sequence_id_t sequence;
  std::string sequence_name;
  std::string what;    // which frames or rows of the sequence are of this run
  std::string status;  // still running / killed / failed: reason / interrupted: reason
};

// The unfinished runs of the catalogue (of `session` only when given), oldest first. Empty before schema v3.
std::vector<UnfinishedRun> UnfinishedRuns(const Catalog& catalog, std::optional<session_id_t> session = std::nullopt);
// "sequence 'S': run 7 (triangulate, started ..., killed: pid 12 on host h is gone): frames 0..383 of 1000 ...".
std::string Describe(const UnfinishedRun& run);

// The unfinished runs of `stages` over `sequences`: InputError naming each, for `reader` (e.g. "handrig-fit")
// that would otherwise read their mix of rows, and how to finish them.
void RefuseUnfinishedRuns(const Catalog& catalog, std::span<const SequenceInfo> sequences, const std::string& reader,
                          std::initializer_list<const char*> stages);
// The same runs as warnings (logged, and returned), for a reader that goes on (the annotator).
std::vector<std::string> WarnUnfinishedRuns(const Catalog& catalog, std::span<const SequenceInfo> sequences,
                                            const std::string& reader, std::initializer_list<const char*> stages);

// For `handrig-catalog check`: one problem line per unfinished run of a file of schema `version`.
std::vector<std::string> UnfinishedRunProblems(sqlite3* db, int64_t version);
std::vector<std::string> UnfinishedRunProblems(const Catalog& catalog);

}  // namespace handrig
