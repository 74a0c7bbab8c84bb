#include "triangulation/session_folder.h"

#include <toml++/toml.h>

#include "core/error.h"
#include "core/number.h"
#include "core/paths.h"

namespace handrig {

SessionFolder ReadSessionFolder(const std::filesystem::path& dir) {
  ExpectDirectory(dir, "--input (session folder)");
  const std::filesystem::path path = dir / "session.toml";
  std::error_code ec;
  if (std::filesystem::symlink_status(path, ec).type() != std::filesystem::file_type::not_found)
    ExpectFile(path, "session manifest");
  if (!std::filesystem::is_regular_file(path))
    ThrowInput("{}: no session.toml: --input expects a session folder (docs/session-layout.md)", dir.string());
  toml::table root;
  try {
    root = toml::parse_file(path.string());
  } catch (const toml::parse_error& e) {
    ThrowInput("{}: line {}: {}", path.string(), e.source().begin.line, e.description());
  }
  SessionFolder out;
  out.dir = dir;
  const auto* session = root["session"].as_table();
  if (!session) ThrowInput("{}: missing [session] table", path.string());
  const auto name = (*session)["name"].value<std::string>();
  if (!name || name->empty()) ThrowInput("{}: [session] name is missing", path.string());
  out.name = *name;
  out.fps = CheckRange((*session)["fps"].value<double>().value_or(30.0), path.string() + ": [session] fps", 1.0, 1000.0);
  if (const auto* seqs = (*session)["sequences"].as_array())
    for (const auto& s : *seqs)
      if (auto v = s.value<std::string>()) out.sequences.push_back(*v);
  if (const auto* cameras = root["cameras"].as_array()) {
    for (size_t i = 0; i < cameras->size(); ++i) {
      const auto* t = (*cameras)[i].as_table();
      if (!t) ThrowInput("{}: cameras[{}] is not a table", path.string(), i);
      SessionFolder::CameraEntry c;
      c.name = (*t)["name"].value<std::string>().value_or("");
      if (c.name.empty()) ThrowInput("{}: cameras[{}].name is missing", path.string(), i);
      const std::string where = fmt::format("{}: cameras[{}]", path.string(), i);
      c.width = CheckedNarrow<int>((*t)["width"].value<int64_t>().value_or(0), where + ".width", 0, kMaxImageSide);
      c.height = CheckedNarrow<int>((*t)["height"].value<int64_t>().value_or(0), where + ".height", 0, kMaxImageSide);
      out.cameras.push_back(c);
    }
  }
  return out;
}

}  // namespace handrig
