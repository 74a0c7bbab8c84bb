#include "triangulation/dlc_h5.h"

#include <H5Cpp.h>
#include <fmt/format.h>

#include <charconv>
#include <cstring>
#include <map>

#include "core/error.h"
#include "core/paths.h"

namespace handrig {

namespace {

// A value of the pickles PyTables writes for attributes (protocol 0, text): strings, numbers, None, lists and
// tuples of them. Enough for pandas' column names; anything else is refused.
struct PyValue {
  enum Kind { kNone, kString, kInt, kList, kMark } kind = kNone;
  std::string text;
  int64_t number = 0;
  std::vector<PyValue> items;  // lists and tuples
  static PyValue Make(Kind kind) {
    PyValue p;
    p.kind = kind;
    return p;
  }
};

std::string DecodeRawUnicodeEscape(std::string_view s) {
  std::string out;
  for (size_t i = 0; i < s.size(); ++i) {
    if (s[i] == '\\' && i + 5 < s.size() + 0 && s[i + 1] == 'u') {
      const unsigned code = static_cast<unsigned>(std::stoul(std::string(s.substr(i + 2, 4)), nullptr, 16));
      if (code < 0x80) {
        out += static_cast<char>(code);
      } else if (code < 0x800) {
        out += static_cast<char>(0xC0 | (code >> 6));
        out += static_cast<char>(0x80 | (code & 0x3F));
      } else {
        out += static_cast<char>(0xE0 | (code >> 12));
        out += static_cast<char>(0x80 | ((code >> 6) & 0x3F));
        out += static_cast<char>(0x80 | (code & 0x3F));
      }
      i += 5;
    } else {
      out += s[i];
    }
  }
  return out;
}

PyValue Unpickle(std::string_view data, const std::string& where) {
  std::vector<PyValue> stack;
  std::map<std::string, PyValue> memo;
  size_t pos = 0;
  auto line = [&]() {
    const size_t nl = data.find('\n', pos);
    if (nl == std::string_view::npos) ThrowInput("{}: a truncated pickle", where);
    std::string_view l = data.substr(pos, nl - pos);
    pos = nl + 1;
    return l;
  };
  auto pop_to_mark = [&]() {
    std::vector<PyValue> items;
    while (!stack.empty() && stack.back().kind != PyValue::kMark) {
      items.insert(items.begin(), std::move(stack.back()));
      stack.pop_back();
    }
    if (stack.empty()) ThrowInput("{}: a pickle without its MARK", where);
    stack.pop_back();
    return items;
  };
  auto push = [&](PyValue::Kind kind) -> PyValue& {
    stack.push_back(PyValue::Make(kind));
    return stack.back();
  };
  while (pos < data.size()) {
    const char op = data[pos++];
    switch (op) {
      case '(':
        push(PyValue::kMark);
        break;
      case 'l':
      case 't': {
        std::vector<PyValue> items = pop_to_mark();
        push(PyValue::kList).items = std::move(items);
        break;
      }
      case ']':
      case ')':
        push(PyValue::kList);
        break;
      case 'a':
      case 'e': {
        std::vector<PyValue> items;
        if (op == 'a') {
          if (stack.size() < 2) ThrowInput("{}: a pickle APPEND without a list", where);
          items.push_back(std::move(stack.back()));
          stack.pop_back();
        } else {
          items = pop_to_mark();
        }
        if (stack.empty() || stack.back().kind != PyValue::kList)
          ThrowInput("{}: a pickle APPEND without a list", where);
        for (auto& i : items) stack.back().items.push_back(std::move(i));
        break;
      }
      case 'p':
        if (stack.empty()) ThrowInput("{}: a pickle PUT on an empty stack", where);
        memo[std::string(line())] = stack.back();
        break;
      case 'g': {
        const auto it = memo.find(std::string(line()));
        if (it == memo.end()) ThrowInput("{}: a pickle GET of an unknown memo", where);
        stack.push_back(it->second);
        break;
      }
      case 'V':
        push(PyValue::kString).text = DecodeRawUnicodeEscape(line());
        break;
      case 'S': {
        const std::string_view l = line();
        if (l.size() < 2 || (l.front() != '\'' && l.front() != '"')) ThrowInput("{}: a pickle STRING unquoted", where);
        push(PyValue::kString).text = std::string(l.substr(1, l.size() - 2));
        break;
      }
      case 'I':
      case 'L': {
        std::string_view l = line();
        if (!l.empty() && l.back() == 'L') l.remove_suffix(1);
        int64_t v = 0;
        const auto [end, ec] = std::from_chars(l.data(), l.data() + l.size(), v);
        if (ec != std::errc() || end != l.data() + l.size()) ThrowInput("{}: a pickle INT that is no number", where);
        push(PyValue::kInt).number = v;
        break;
      }
      case 'N':
        push(PyValue::kNone);
        break;
      case '.':
        if (stack.size() != 1) ThrowInput("{}: a pickle that does not end with one value", where);
        return stack.back();
      default:
        ThrowInput("{}: pickle opcode '{}' is not one pandas writes for column names", where, op);
    }
  }
  ThrowInput("{}: a pickle without STOP", where);
}

std::string ReadStringAttribute(const H5::H5Object& object, const char* name) {
  const H5::Attribute a = object.openAttribute(name);
  const H5::DataType type = a.getDataType();
  if (type.getClass() != H5T_STRING) return {};
  std::string s;
  if (H5::StrType(a.getStrType()).isVariableStr()) {
    a.read(type, s);
  } else {
    s.resize(type.getSize());
    a.read(type, s.data());
  }
  return s;
}

}  // namespace

DlcTable ReadDlcH5Table(const std::filesystem::path& path) {
  ExpectFile(path, "DeepLabCut .h5 file");
  H5::Exception::dontPrint();
  const std::string where = path.string();
  try {
    if (!H5::H5File::isHdf5(path.c_str())) ThrowInput("{}: not an HDF5 file", where);
    H5::H5File file(path.c_str(), H5F_ACC_RDONLY);
    DlcTable out;
    for (hsize_t i = 0; i < file.getNumObjs() && out.key.empty(); ++i)
      if (file.getObjTypeByIdx(i) == H5G_GROUP) {
        const std::string name = file.getObjnameByIdx(i);
        if (file.openGroup(name).nameExists("table")) out.key = name;
      }
    if (out.key.empty())
      ThrowInput("{}: no pandas frame table (DeepLabCut writes one under 'df_with_missing' with format='table')",
                 where);
    const H5::DataSet table = file.openDataSet(out.key + "/table");
    const std::string table_where = fmt::format("{}: /{}/table", where, out.key);
    for (const char* other : {"values_block_1", "FIELD_2_NAME"})
      if (table.attrExists(other))
        ThrowInput("{}: more than one block of values (columns of several types): not a DeepLabCut table", table_where);
    if (!table.attrExists("values_block_0_kind"))
      ThrowInput("{}: no column names (values_block_0_kind): not a pandas frame table", table_where);
    const PyValue kind = Unpickle(ReadStringAttribute(table, "values_block_0_kind"), table_where + " column names");
    if (kind.kind != PyValue::kList) ThrowInput("{}: the column names are not a list", table_where);
    for (const PyValue& column : kind.items) {
      const std::vector<PyValue>* parts = column.kind == PyValue::kList ? &column.items : nullptr;
      if (parts && parts->size() == 4)
        ThrowInput(
            "{}: a multi-animal DeepLabCut table (scorer, individuals, bodyparts, coords) is not supported: "
            "export one individual per file",
            table_where);
      if (!parts || parts->size() != 3 || (*parts)[1].kind != PyValue::kString || (*parts)[2].kind != PyValue::kString)
        ThrowInput("{}: the columns are not DeepLabCut's (scorer, bodyparts, coords)", table_where);
      out.bodyparts.push_back((*parts)[1].text);
      out.coords.push_back((*parts)[2].text);
    }
    const H5::CompType file_type = table.getCompType();
    if (file_type.getMemberIndex("index") < 0 || file_type.getMemberIndex("values_block_0") < 0)
      ThrowInput("{}: no index and values_block_0 columns", table_where);
    const hsize_t columns = out.bodyparts.size();
    const size_t row_size = sizeof(int64_t) + columns * sizeof(double);
    H5::CompType memory(row_size);
    memory.insertMember("index", 0, H5::PredType::NATIVE_INT64);
    const H5::ArrayType block(H5::PredType::NATIVE_DOUBLE, 1, &columns);
    memory.insertMember("values_block_0", sizeof(int64_t), block);
    const H5::DataType file_block = file_type.getMemberDataType(file_type.getMemberIndex("values_block_0"));
    if (file_block.getSize() != columns * sizeof(double))
      ThrowInput("{}: {} values per row for {} column names", table_where, file_block.getSize() / sizeof(double),
                 columns);
    const hssize_t rows = table.getSpace().getSimpleExtentNpoints();
    std::vector<char> buffer(static_cast<size_t>(rows) * row_size);
    if (rows > 0) table.read(buffer.data(), memory);
    out.frames.resize(rows);
    out.values.resize(static_cast<size_t>(rows) * columns);
    for (hssize_t r = 0; r < rows; ++r) {
      const char* row = buffer.data() + r * row_size;
      std::memcpy(&out.frames[r], row, sizeof(int64_t));
      std::memcpy(&out.values[r * columns], row + sizeof(int64_t), columns * sizeof(double));
    }
    return out;
  } catch (const H5::Exception& e) {
    ThrowInput("{}: cannot read as HDF5 ({})", where, e.getDetailMsg());
  }
}

std::vector<CsvFrame> ReadDlcH5(const std::filesystem::path& path, const ParseContext& context) {
  const DlcTable t = ReadDlcH5Table(path);
  for (int64_t f : t.frames)
    if (f < 0) ThrowInput("{}: frame index {} is negative", path.string(), f);
  std::vector<CsvFrame> out = DlcTableToViews(t.bodyparts, t.coords, t.frames, t.values, context);
  for (size_t i = 0; i < out.size(); ++i) out[i].line = static_cast<int>(i + 1);  // the table's row
  return out;
}

}  // namespace handrig
