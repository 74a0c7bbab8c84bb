#include "core/catalog_runs.h"

#include <signal.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <functional>
#include <map>

#include "core/catalog_internal.h"
#include "core/safe_text.h"
#include "core/stop_signals.h"

namespace handrig {

namespace {

std::string HostName() {
  char buf[256] = {};
  if (::gethostname(buf, sizeof(buf) - 1) != 0) return "";
  return buf;
}

RunState ParseState(const std::string& s) {
  if (s == "in_progress") return RunState::kInProgress;
  if (s == "failed") return RunState::kFailed;
  if (s == "interrupted") return RunState::kInterrupted;
  return RunState::kComplete;
}

nlohmann::json ParseOr(const std::string& text) {
  auto j = nlohmann::json::parse(text, nullptr, /*allow_exceptions=*/false);
  return j.is_object() ? j : nlohmann::json::object();
}

template <typename T>
T Get(const nlohmann::json& j, const char* key, T fallback) {
  const auto it = j.find(key);
  if (it == j.end()) return fallback;
  try {
    return it->get<T>();
  } catch (const nlohmann::json::exception&) {
    return fallback;
  }
}

// The ids of the sequences a run rewrites (progress_json "sequences": [{"id", "name"}]).
std::vector<int64_t> SequencesOf(const nlohmann::json& progress) {
  std::vector<int64_t> out;
  const auto it = progress.find("sequences");
  if (it == progress.end() || !it->is_array()) return out;
  for (const auto& s : *it)
    if (s.is_object() && s.contains("id") && s["id"].is_number_integer()) out.push_back(s["id"].get<int64_t>());
  return out;
}

// Whether a run in progress may still be running: its pid exists on this host (or it ran on another host).
std::string InProgressStatus(const nlohmann::json& progress) {
  const int64_t pid = Get<int64_t>(progress, "pid", 0);
  const std::string host = Get<std::string>(progress, "host", "");
  if (pid <= 0) return "in progress";
  if (host != HostName()) return fmt::format("in progress on host {} (pid {}), or killed there", host, pid);
  const bool alive = ::kill(static_cast<pid_t>(pid), 0) == 0 || errno == EPERM;
  return alive ? fmt::format("in progress (pid {} on this host is running)", pid)
               : fmt::format("killed or crashed (pid {} on this host is gone)", pid);
}

// What of sequence `seq` run `progress` has committed, for its stage.
// Returns nullopt when the sequence holds nothing of the run mixed with older rows.
std::optional<std::string> WhatOf(const std::string& stage, const nlohmann::json& progress, int64_t seq) {
  if (stage == "import") {
    const int64_t rows = Get<int64_t>(progress, "rows_stored", 0);
    const int64_t deleted = Get<int64_t>(progress, "old_rows_deleted", 0);
    return fmt::format(
        "its detector keypoints are partial: the {} rows of before were deleted and {} rows of this run stored "
        "before it stopped",
        deleted, rows);
  }
  // triangulate: sequences done are whole (every frame of this run), those not begun are whole (the run before).
  for (const auto& d : progress.value("sequences_done", nlohmann::json::array()))
    if (d.is_number_integer() && d.get<int64_t>() == seq) return std::nullopt;
  const nlohmann::json current = progress.value("current", nlohmann::json::object());
  if (!current.is_object() || Get<int64_t>(current, "sequence", -1) != seq) return std::nullopt;
  const int64_t frames = Get<int64_t>(current, "frames_done", 0);
  const int64_t total = Get<int64_t>(current, "frames_total", 0);
  const int64_t first = Get<int64_t>(current, "first_index", 0);
  const int64_t last = Get<int64_t>(current, "last_index", 0);
  if (frames == 0) return std::nullopt;
  if (Get<bool>(current, "joints_at_end", false))
    return fmt::format(
        "frames {}..{} ({} of {}) have this run's view scores and review flags, the other frames still hold what "
        "they held before this run; every frame still has the 3D joints it had before (this run smooths or fills, "
        "and writes its joints at the end)",
        first, last, frames, total);
  return fmt::format(
      "frames {}..{} ({} of {}) have this run's 3D joints, view scores and review flags, the other frames still "
      "hold what they held before this run",
      first, last, frames, total);
}

struct RunRow {
  int64_t id = 0;
  std::string stage, started_at, state;
  nlohmann::json progress;
};

// (name, session id) of a sequence; nullopt when it is gone.
using SequenceLookup = std::function<std::optional<std::pair<std::string, int64_t>>(int64_t)>;

// The unfinished runs that matter among every import and triangulate run (oldest first), in order.
std::vector<UnfinishedRun> FindUnfinishedIn(const std::vector<RunRow>& runs, const SequenceLookup& lookup,
                                            std::optional<int64_t> session) {
  std::vector<UnfinishedRun> out;
  // The newest complete run of each stage over each sequence.
  std::map<std::pair<std::string, int64_t>, int64_t> complete;
  for (const RunRow& r : runs)
    if (ParseState(r.state) == RunState::kComplete)
      for (int64_t s : SequencesOf(r.progress)) complete[{r.stage, s}] = r.id;

  for (const RunRow& r : runs) {
    const RunState state = ParseState(r.state);
    if (state == RunState::kComplete) continue;
    for (int64_t s : SequencesOf(r.progress)) {
      const auto done = complete.find({r.stage, s});
      if (done != complete.end() && done->second > r.id) continue;  // a later run over the sequence completed
      const auto what = WhatOf(r.stage, r.progress, s);
      if (!what) continue;
      const auto seq = lookup(s);
      if (!seq) continue;  // the sequence is gone (a take the failed import made)
      if (session && seq->second != *session) continue;
      UnfinishedRun u;
      u.run = run_id_t(r.id);
      u.stage = r.stage;
      u.state = state;
      u.started_at = r.started_at;
      u.sequence = sequence_id_t(s);
      u.sequence_name = seq->first;
      u.what = *what;
      const std::string reason = Get<std::string>(r.progress, "stop_reason", "");
      u.status = state == RunState::kInProgress ? InProgressStatus(r.progress)
                 : state == RunState::kFailed   ? "failed" + (reason.empty() ? "" : ": " + reason)
                                                : "interrupted" + (reason.empty() ? "" : " by " + reason);
      out.push_back(std::move(u));
    }
  }
  return out;
}

constexpr const char* kRunsSql =
    "SELECT run_id, stage, started_at, state, progress_json FROM runs WHERE stage IN ('import', 'triangulate') "
    "ORDER BY run_id";
constexpr const char* kSequenceSql = "SELECT name, session_id FROM sequences WHERE sequence_id = ?1";

// On an SQLite handle of its own (handrig-catalog check of a file that may be damaged).
std::vector<UnfinishedRun> FindUnfinished(sqlite3* db, int64_t version, std::optional<int64_t> session) {
  if (version < 3) return {};
  std::vector<RunRow> runs;
  sqlite3_stmt* st = nullptr;
  if (sqlite3_prepare_v2(db, kRunsSql, -1, &st, nullptr) != SQLITE_OK) {
    sqlite3_finalize(st);
    return {};
  }
  auto text = [&](sqlite3_stmt* q, int c) {
    const auto* p = sqlite3_column_text(q, c);
    return p ? std::string(reinterpret_cast<const char*>(p), sqlite3_column_bytes(q, c)) : std::string();
  };
  while (sqlite3_step(st) == SQLITE_ROW)
    runs.push_back({sqlite3_column_int64(st, 0), text(st, 1), text(st, 2), text(st, 3), ParseOr(text(st, 4))});
  sqlite3_finalize(st);
  sqlite3_stmt* seq = nullptr;
  sqlite3_prepare_v2(db, kSequenceSql, -1, &seq, nullptr);
  auto out = FindUnfinishedIn(runs, [&](int64_t s) -> std::optional<std::pair<std::string, int64_t>> {
    if (!seq) return std::pair<std::string, int64_t>{"", -1};
    sqlite3_reset(seq);
    sqlite3_bind_int64(seq, 1, s);
    if (sqlite3_step(seq) != SQLITE_ROW) return std::nullopt;
    return std::pair<std::string, int64_t>{text(seq, 0), sqlite3_column_int64(seq, 1)};
  }, session);
  sqlite3_finalize(seq);
  return out;
}

// Through the catalogue's statements (either backend).
std::vector<UnfinishedRun> FindUnfinished(const Catalog& catalog, std::optional<int64_t> session) {
  if (catalog.schema_version() < 3) return {};
  std::vector<RunRow> runs;
  {
    Statement st(catalog, kRunsSql);
    while (st.Step()) runs.push_back({st.Int(0), st.Text(1), st.Text(2), st.Text(3), ParseOr(st.Text(4))});
  }
  Statement seq(catalog, kSequenceSql);
  return FindUnfinishedIn(runs, [&](int64_t s) -> std::optional<std::pair<std::string, int64_t>> {
    seq.Reset();
    seq.Bind(1, s);
    if (!seq.Step()) return std::nullopt;
    auto found = std::pair<std::string, int64_t>{seq.Text(0), seq.Int(1)};
    seq.Reset();
    return found;
  }, session);
}

std::string Remedy(const UnfinishedRun& u) {
  return u.stage == "import" ? fmt::format("import the detections of '{}' again", u.sequence_name)
                             : fmt::format("run handrig-triangulate over '{}' again", u.sequence_name);
}

bool Wanted(const UnfinishedRun& u, std::span<const SequenceInfo> sequences,
            std::initializer_list<const char*> stages) {
  const bool stage = std::any_of(stages.begin(), stages.end(), [&](const char* s) { return u.stage == s; });
  const bool sequence =
      std::any_of(sequences.begin(), sequences.end(), [&](const SequenceInfo& s) { return s.id == u.sequence; });
  return stage && sequence;
}

}  // namespace

const char* RunStateName(RunState state) {
  switch (state) {
    case RunState::kInProgress:
      return "in_progress";
    case RunState::kComplete:
      return "complete";
    case RunState::kFailed:
      return "failed";
    case RunState::kInterrupted:
      return "interrupted";
  }
  return "complete";
}

RunState StateOfRun(const Catalog& catalog, run_id_t id) {
  if (catalog.schema_version() < 3) {
    Statement st(catalog, "SELECT 1 FROM runs WHERE run_id = ?1");
    st.Bind(1, id);
    if (!st.Step()) ThrowInput("{}: no run {}", catalog.path().string(), id.value);
    return RunState::kComplete;
  }
  Statement st(catalog, "SELECT state FROM runs WHERE run_id = ?1");
  st.Bind(1, id);
  if (!st.Step()) ThrowInput("{}: no run {}", catalog.path().string(), id.value);
  return ParseState(st.Text(0));
}

StageRun::StageRun(Catalog& catalog, RunInfo info, std::vector<SequenceInfo> sequences)
    : catalog_(catalog), info_(std::move(info)), sequences_(std::move(sequences)) {
  if (info_.started_at.empty()) info_.started_at = NowUtc();
  if (info_.options_json.empty()) info_.options_json = "{}";
}

nlohmann::json StageRun::Progress() const {
  nlohmann::json p = progress_.is_object() ? progress_ : nlohmann::json::object();
  nlohmann::json seqs = nlohmann::json::array();
  for (const auto& s : sequences_) seqs.push_back({{"id", s.id.value}, {"name", s.name}});
  p["sequences"] = seqs;
  p["pid"] = static_cast<int64_t>(::getpid());
  p["host"] = HostName();
  p["batches"] = batches_;
  return p;
}

void StageRun::Mark(const nlohmann::json& progress) {
  HR_CHECK(catalog_.InTransaction(), "StageRun::Mark outside a transaction");
  progress_ = progress;
  ++batches_;
  const std::string text = DumpJson(Progress());
  if (!id_) {
    Statement st(catalog_,
                 "INSERT INTO runs(stage, session_id, started_at, options_json, summary_json, state, progress_json) "
                 "VALUES(?1, ?2, ?3, ?4, '{}', 'in_progress', ?5)");
    st.Bind(1, info_.stage).Bind(2, info_.session).Bind(3, info_.started_at).Bind(4, info_.options_json);
    st.Bind(5, text).Run();
    id_ = run_id_t(catalog_.LastInsertId());
  } else {
    Statement st(catalog_, "UPDATE runs SET progress_json = ?2 WHERE run_id = ?1");
    st.Bind(1, *id_).Bind(2, text).Run();
  }
}

run_id_t StageRun::Complete(const nlohmann::json& summary) {
  auto tx = catalog_.Begin();
  // A failed transaction of a batch leaves the id of a row that was rolled back: look again.
  if (id_) {
    Statement st(catalog_, "SELECT 1 FROM runs WHERE run_id = ?1");
    st.Bind(1, *id_);
    if (!st.Step()) id_.reset();
  }
  if (!id_) Mark(progress_);
  nlohmann::json p = Progress();
  p.erase("pid");
  p.erase("host");
  Statement st(catalog_,
               "UPDATE runs SET state = 'complete', summary_json = ?2, progress_json = ?3, finished_at = ?4 "
               "WHERE run_id = ?1");
  st.Bind(1, *id_).Bind(2, DumpJson(summary)).Bind(3, DumpJson(p)).Bind(4, NowUtc()).Run();
  tx.Commit();
  return *id_;
}

std::string StageRun::Stop(RunState state, const std::string& reason) {
  try {
    // The row of a batch whose transaction was rolled back is not there: then nothing of this run is.
    // What was committed is what the row says (the last Mark may belong to a transaction that failed).
    std::optional<nlohmann::json> stored;
    if (id_) {
      Statement st(catalog_, "SELECT progress_json FROM runs WHERE run_id = ?1");
      st.Bind(1, *id_);
      if (st.Step()) stored = ParseOr(st.Text(0));
    }
    if (!stored)
      return fmt::format("nothing of this {} run was stored: the catalogue holds what it held before", info_.stage);
    const int64_t batches = Get<int64_t>(*stored, "batches", 0);
    std::string marked;
    try {
      nlohmann::json p = *stored;
      p["stop_reason"] = SafeText(reason);
      auto tx = catalog_.Begin();
      Statement st(catalog_, "UPDATE runs SET state = ?2, progress_json = ?3, finished_at = ?4 WHERE run_id = ?1");
      st.Bind(1, *id_).Bind(2, RunStateName(state)).Bind(3, DumpJson(p)).Bind(4, NowUtc()).Run();
      tx.Commit();
      marked = fmt::format("run {} is marked {}", id_->value, RunStateName(state));
    } catch (const std::exception& e) {
      marked = fmt::format("run {} stays marked in progress (marking it {} failed too: {})", id_->value,
                           RunStateName(state), e.what());
    }
    std::vector<std::string> parts;
    for (const auto& u : UnfinishedRuns(catalog_))
      if (u.run == *id_) parts.push_back(fmt::format("sequence '{}': {}", u.sequence_name, u.what));
    const std::string remedy =
        info_.stage == "import" ? "import the detections again" : "run handrig-triangulate again";
    if (parts.empty())
      return fmt::format(
          "{} batches of this run were committed before it stopped; {}; no sequence holds a mix of "
          "its rows with older ones",
          batches, marked);
    return fmt::format(
        "{} batches of this run were committed before it stopped: {}; {}: handrig-catalog check lists it and the "
        "stages that read these rows refuse the sequence until a run completes ({})",
        batches, fmt::join(parts, "; "), marked, remedy);
  } catch (const std::exception& e) {
    return fmt::format("what this run left could not be read back ({}); handrig-catalog check lists it", e.what());
  }
}

void WriteRun(StageRun& run, const std::function<void()>& write, const std::function<std::string()>& cleanup) {
  auto stop = [&](RunState state, const std::string& reason) {
    std::string note;
    if (cleanup) {
      try {
        note = cleanup();
      } catch (const std::exception& e) {
        note = fmt::format("removing what it created failed: {}", e.what());
      }
    }
    const std::string held = run.Stop(state, reason);
    return note.empty() ? held : held + "; " + note;
  };
  try {
    write();
  } catch (const Interrupted& e) {
    const std::string held = stop(RunState::kInterrupted, SignalName(e.signal()));
    throw Interrupted(e.signal(), fmt::format("stopped by {}: {}", SignalName(e.signal()), held));
  } catch (const InputError& e) {
    const std::string held = stop(RunState::kFailed, e.what());
    ThrowInputMessage(fmt::format("{}. {}", e.what(), held));
  } catch (const std::exception& e) {
    const std::string held = stop(RunState::kFailed, e.what());
    spdlog::error("{}", held);
    throw;
  }
}

std::vector<UnfinishedRun> UnfinishedRuns(const Catalog& catalog, std::optional<session_id_t> session) {
  return FindUnfinished(catalog, session ? std::optional<int64_t>(session->value) : std::nullopt);
}

std::string Describe(const UnfinishedRun& u) {
  return fmt::format("sequence '{}': run {} ({}, started {}, {}): {}", u.sequence_name, u.run.value, u.stage,
                     u.started_at, u.status, u.what);
}

void RefuseUnfinishedRuns(const Catalog& catalog, std::span<const SequenceInfo> sequences, const std::string& reader,
                          std::initializer_list<const char*> stages) {
  std::vector<std::string> lines, remedies;
  for (const auto& u : UnfinishedRuns(catalog)) {
    if (!Wanted(u, sequences, stages)) continue;
    lines.push_back(Describe(u));
    remedies.push_back(Remedy(u));
  }
  if (lines.empty()) return;
  ThrowInput("{}: {} would read rows of a run that did not complete: {}. Finish it first ({})", catalog.path().string(),
             reader, fmt::join(lines, "; "), fmt::join(remedies, ", "));
}

std::vector<std::string> WarnUnfinishedRuns(const Catalog& catalog, std::span<const SequenceInfo> sequences,
                                            const std::string& reader, std::initializer_list<const char*> stages) {
  std::vector<std::string> out;
  for (const auto& u : UnfinishedRuns(catalog)) {
    if (!Wanted(u, sequences, stages)) continue;
    out.push_back(Describe(u));
    spdlog::warn("{}: {} shows rows of a run that did not complete: {} ({} to finish it)", catalog.path().string(),
                 reader, out.back(), Remedy(u));
  }
  return out;
}

std::vector<std::string> UnfinishedRunProblems(sqlite3* db, int64_t version) {
  std::vector<std::string> out;
  for (const auto& u : FindUnfinished(db, version, std::nullopt))
    out.push_back(SafeText(fmt::format("unfinished run: {} ({} to finish it)", Describe(u), Remedy(u))));
  return out;
}

std::vector<std::string> UnfinishedRunProblems(const Catalog& catalog) {
  std::vector<std::string> out;
  for (const auto& u : FindUnfinished(catalog, std::nullopt))
    out.push_back(SafeText(fmt::format("unfinished run: {} ({} to finish it)", Describe(u), Remedy(u))));
  return out;
}

}  // namespace handrig
