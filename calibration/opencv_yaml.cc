#include "calibration/opencv_yaml.h"

#include <yaml.h>

#include <algorithm>
#include <cctype>
#include <optional>

#include "core/error.h"
#include "core/number.h"
#include "core/safe_text.h"

namespace handrig {

const YamlNode* YamlNode::Find(std::string_view key) const {
  for (size_t i = 0; i < keys.size(); ++i)
    if (keys[i] == key) return &values[i];
  return nullptr;
}

namespace {

struct Parser {
  yaml_parser_t p;
  Parser() { yaml_parser_initialize(&p); }
  ~Parser() { yaml_parser_delete(&p); }
  Parser(const Parser&) = delete;
  Parser& operator=(const Parser&) = delete;
};

struct Event {
  yaml_event_t e{};
  bool valid = false;
  ~Event() {
    if (valid) yaml_event_delete(&e);
  }
};

// A container being filled: a map waits for a key, then for its value.
struct Frame {
  YamlNode node;
  std::optional<std::string> key;
  int key_line = 0;
};

std::string Tag(const yaml_char_t* tag) { return tag ? reinterpret_cast<const char*>(tag) : std::string(); }

int Line(const yaml_mark_t& mark) { return static_cast<int>(std::min<size_t>(mark.line, 1u << 30)) + 1; }

}  // namespace

YamlNode ParseOpenCvYaml(const std::string& original, const std::string& path) {
  // OpenCV writes "%YAML:1.0" as its first line, which YAML 1.1 does not know as a directive: it becomes a
  // comment of the same length, so line and column numbers stay those of the file.
  std::string text = original;
  if (text.rfind("%YAML:", 0) == 0) text[0] = '#';

  Parser parser;
  yaml_parser_set_input_string(&parser.p, reinterpret_cast<const unsigned char*>(text.data()), text.size());
  std::vector<Frame> stack;
  std::optional<YamlNode> root;
  size_t nodes = 0;
  int documents = 0;

  // Hands a finished node to its parent (or makes it the root).
  auto attach = [&](YamlNode node) {
    if (stack.empty()) {
      root = std::move(node);
      return;
    }
    Frame& parent = stack.back();
    if (parent.node.IsSequence()) {
      parent.node.items.push_back(std::move(node));
    } else if (!parent.key) {
      if (!node.IsScalar())
        ThrowInput("{}: line {}: a map key that is a {} (OpenCV's keys are names)", path, node.line,
                   node.IsMap() ? "map" : "sequence");
      if (parent.node.Find(node.text))
        ThrowInput("{}: line {}: key '{}' appears twice in one map", path, node.line, SafeText(node.text));
      parent.key = std::move(node.text);
      parent.key_line = node.line;
    } else {
      parent.node.keys.push_back(std::move(*parent.key));
      parent.node.values.push_back(std::move(node));
      parent.key.reset();
    }
  };

  for (bool done = false; !done;) {
    Event ev;
    if (!yaml_parser_parse(&parser.p, &ev.e)) {
      const char* problem = parser.p.problem ? parser.p.problem : "unreadable YAML";
      const int line = Line(parser.p.problem_mark);
      if (parser.p.context)
        ThrowInput("{}: line {}: not readable YAML ({} {})", path, line, SafeText(parser.p.context),
                   SafeText(problem));
      ThrowInput("{}: line {}: not readable YAML ({})", path, line, SafeText(problem));
    }
    ev.valid = true;
    const int line = Line(ev.e.start_mark);
    const auto count = [&] {
      if (++nodes > kYamlMaxNodes)
        ThrowInput("{}: line {}: more than {} YAML nodes; not a calibration file", path, line, kYamlMaxNodes);
    };
    switch (ev.e.type) {
      case YAML_STREAM_END_EVENT:
        done = true;
        break;
      case YAML_DOCUMENT_START_EVENT:
        if (++documents > 1)
          ThrowInput("{}: line {}: a second YAML document (this reader takes files of one document)", path, line);
        break;
      case YAML_ALIAS_EVENT:
        ThrowInput("{}: line {}: a YAML alias (*{}); write the value out, OpenCV's format has none", path, line,
                   SafeText(Tag(ev.e.data.alias.anchor)));
      case YAML_SCALAR_EVENT: {
        count();
        YamlNode n;
        n.line = line;
        n.tag = Tag(ev.e.data.scalar.tag);
        n.text.assign(reinterpret_cast<const char*>(ev.e.data.scalar.value), ev.e.data.scalar.length);
        n.plain = ev.e.data.scalar.style == YAML_PLAIN_SCALAR_STYLE;
        attach(std::move(n));
        break;
      }
      case YAML_SEQUENCE_START_EVENT:
      case YAML_MAPPING_START_EVENT: {
        count();
        if (static_cast<int>(stack.size()) >= kYamlMaxDepth)
          ThrowInput("{}: line {}: nested deeper than {} levels; not a calibration file", path, line, kYamlMaxDepth);
        Frame f;
        f.node.line = line;
        const bool seq = ev.e.type == YAML_SEQUENCE_START_EVENT;
        f.node.kind = seq ? YamlNode::Kind::kSequence : YamlNode::Kind::kMap;
        f.node.tag = Tag(seq ? ev.e.data.sequence_start.tag : ev.e.data.mapping_start.tag);
        stack.push_back(std::move(f));
        break;
      }
      case YAML_SEQUENCE_END_EVENT:
      case YAML_MAPPING_END_EVENT: {
        // libyaml pairs start and end events, and a map always ends after a value.
        YamlNode n = std::move(stack.back().node);
        stack.pop_back();
        attach(std::move(n));
        break;
      }
      default:
        break;
    }
  }
  if (!root) ThrowInput("{}: an empty YAML file", path);
  return std::move(*root);
}

double YamlDouble(const YamlNode& node, const std::string& where) {
  if (!node.IsScalar()) ThrowInput("{} (line {}): is a {}, not a number", where, node.line,
                                   node.IsMap() ? "map" : "sequence");
  if (!node.plain) ThrowInput("{} (line {}): is quoted text, not a number", where, node.line);
  std::string_view t = node.text;
  std::string lower(t);
  std::transform(lower.begin(), lower.end(), lower.begin(), [](unsigned char c) { return std::tolower(c); });
  // YAML 1.1's .nan and .inf, OpenCV's way of writing them.
  if (lower == ".nan" || lower == ".inf" || lower == "+.inf" || lower == "-.inf")
    ThrowInput("{} (line {}): holds a value that is not finite ({})", where, node.line, node.text);
  if (!t.empty() && t.front() == '+') t.remove_prefix(1);
  return ParseDouble(t, fmt::format("{} (line {})", where, node.line));
}

long long YamlInt(const YamlNode& node, const std::string& where, long long lo, long long hi) {
  if (!node.IsScalar() || !node.plain)
    ThrowInput("{} (line {}): is not an integer", where, node.line);
  std::string_view t = node.text;
  if (!t.empty() && t.front() == '+') t.remove_prefix(1);
  return ParseInt(t, fmt::format("{} (line {})", where, node.line), lo, hi);
}

std::string YamlText(const YamlNode& node, const std::string& where) {
  if (!node.IsScalar()) ThrowInput("{} (line {}): is a {}, not text", where, node.line,
                                   node.IsMap() ? "map" : "sequence");
  return node.text;
}

}  // namespace handrig
