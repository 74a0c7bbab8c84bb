#include "core/npy.h"

#include <zip.h>

#include <charconv>
#include <cstring>
#include <fstream>
#include <memory>
#include <regex>

#include "core/error.h"
#include "core/paths.h"

namespace handrig {

namespace {

// Bytes per element of a numeric little-endian descr ('<f4', '|u1', ...); InputError for anything else.
size_t ItemSize(const std::string& descr, const std::string& what) {
  if (descr.size() < 3) ThrowInput("{}: unsupported dtype '{}'", what, descr);
  if (descr[0] == '>') ThrowInput("{}: big-endian dtype '{}' is not supported", what, descr);
  if (descr[0] != '<' && descr[0] != '|' && descr[0] != '=')
    ThrowInput("{}: dtype '{}' has no byte order this reader knows (<, | or =)", what, descr);
  if (descr[1] != 'f' && descr[1] != 'i' && descr[1] != 'u' && descr[1] != 'b')
    ThrowInput("{}: dtype '{}' is not a number type (f, i, u or b)", what, descr);
  size_t size = 0;
  const char* end = descr.data() + descr.size();
  const auto [ptr, ec] = std::from_chars(descr.data() + 2, end, size);
  if (ec != std::errc() || ptr != end || (size != 1 && size != 2 && size != 4 && size != 8))
    ThrowInput("{}: dtype '{}' has an item size other than 1, 2, 4 or 8 bytes", what, descr);
  return size;
}

template <typename T>
NpyArray Make(const std::string& descr, std::vector<size_t> shape, const std::vector<T>& values) {
  NpyArray a;
  a.descr = descr;
  a.shape = std::move(shape);
  HR_CHECK(a.size() == values.size(), "shape holds {} elements, {} given", a.size(), values.size());
  a.data.resize(values.size() * sizeof(T));
  if (!values.empty()) std::memcpy(a.data.data(), values.data(), a.data.size());
  return a;
}

}  // namespace

size_t NpyArray::size() const {
  size_t n = 1;
  for (size_t s : shape) n *= s;
  return n;
}

size_t NpyArray::itemsize() const { return ItemSize(descr, "npy"); }

std::vector<double> NpyArray::ToDoubles() const {
  const size_t n = size();
  std::vector<double> out(n);
  const char kind = descr.size() >= 2 ? descr[1] : '?';
  const size_t isz = itemsize();
  const uint8_t* p = data.data();
  for (size_t i = 0; i < n; ++i, p += isz) {
    if (kind == 'f' && isz == 4) { float v; std::memcpy(&v, p, 4); out[i] = v; }
    else if (kind == 'f' && isz == 8) { double v; std::memcpy(&v, p, 8); out[i] = v; }
    else if (kind == 'i' && isz == 4) { int32_t v; std::memcpy(&v, p, 4); out[i] = v; }
    else if (kind == 'i' && isz == 8) { int64_t v; std::memcpy(&v, p, 8); out[i] = static_cast<double>(v); }
    else if (kind == 'u' && isz == 4) { uint32_t v; std::memcpy(&v, p, 4); out[i] = v; }
    else if (kind == 'u' && isz == 8) { uint64_t v; std::memcpy(&v, p, 8); out[i] = static_cast<double>(v); }
    else if ((kind == 'u' || kind == 'b') && isz == 1) { out[i] = *p; }
    else ThrowInput("npy: dtype '{}' cannot be converted to numbers", descr);
  }
  return out;
}

NpyArray NpyArray::Float32(std::vector<size_t> shape, const std::vector<float>& v) { return Make("<f4", std::move(shape), v); }
NpyArray NpyArray::Float64(std::vector<size_t> shape, const std::vector<double>& v) { return Make("<f8", std::move(shape), v); }
NpyArray NpyArray::Int64(std::vector<size_t> shape, const std::vector<int64_t>& v) { return Make("<i8", std::move(shape), v); }
NpyArray NpyArray::UInt8(std::vector<size_t> shape, const std::vector<uint8_t>& v) { return Make("|u1", std::move(shape), v); }

std::string EncodeNpy(const NpyArray& a) {
  HR_CHECK(a.data.size() == a.size() * a.itemsize(), "npy data size does not match its shape");
  std::string shape = "(";
  for (size_t i = 0; i < a.shape.size(); ++i) shape += std::to_string(a.shape[i]) + (a.shape.size() == 1 ? "," : i + 1 < a.shape.size() ? ", " : "");
  shape += ")";
  std::string header = "{'descr': '" + a.descr + "', 'fortran_order': False, 'shape': " + shape + ", }";
  const size_t unpadded = 10 + header.size() + 1;  // magic(6)+version(2)+len(2)+header+'\n'
  header.append((64 - unpadded % 64) % 64, ' ');
  header += '\n';
  std::string out = "\x93NUMPY";
  out += '\x01';
  out += '\x00';
  const uint16_t len = static_cast<uint16_t>(header.size());
  out += static_cast<char>(len & 0xff);
  out += static_cast<char>(len >> 8);
  out += header;
  out.append(reinterpret_cast<const char*>(a.data.data()), a.data.size());
  return out;
}

NpyArray DecodeNpy(const std::string& bytes, const std::string& what) {
  if (bytes.size() < 10 || bytes.compare(0, 6, "\x93NUMPY") != 0) ThrowInput("{}: not a .npy array (bad magic)", what);
  const int major = static_cast<unsigned char>(bytes[6]);
  size_t header_len = 0, offset = 0;
  if (major == 1) {
    header_len = static_cast<unsigned char>(bytes[8]) | (static_cast<unsigned char>(bytes[9]) << 8);
    offset = 10;
  } else if (major == 2 || major == 3) {
    if (bytes.size() < 12) ThrowInput("{}: truncated .npy header", what);
    for (int i = 0; i < 4; ++i) header_len |= static_cast<size_t>(static_cast<unsigned char>(bytes[8 + i])) << (8 * i);
    offset = 12;
  } else {
    ThrowInput("{}: unsupported .npy version {}", what, major);
  }
  if (bytes.size() < offset + header_len) ThrowInput("{}: truncated .npy header", what);
  const std::string header = bytes.substr(offset, header_len);
  static const std::regex descr_re(R"('descr'\s*:\s*'([^']+)')");
  static const std::regex fortran_re(R"('fortran_order'\s*:\s*(True|False))");
  static const std::regex shape_re(R"('shape'\s*:\s*\(([^)]*)\))");
  std::smatch m;
  NpyArray a;
  if (!std::regex_search(header, m, descr_re)) ThrowInput("{}: .npy header has no descr", what);
  a.descr = m[1];
  if (!std::regex_search(header, m, fortran_re)) ThrowInput("{}: .npy header has no fortran_order", what);
  if (m[1] == "True") ThrowInput("{}: Fortran-ordered arrays are not supported; save with np.ascontiguousarray", what);
  if (!std::regex_search(header, m, shape_re)) ThrowInput("{}: .npy header has no shape", what);
  const std::string dims = m[1];
  static const std::regex num_re(R"(\d+)");
  if (a.descr == "|O" || a.descr.find('U') != std::string::npos || a.descr.find('S') != std::string::npos)
    ThrowInput("{}: dtype '{}' is not numeric (save with allow_pickle=False)", what, a.descr);
  // The element count is checked against the bytes present while it is multiplied: a header claiming
  // 10^30 elements is refused, never allocated or wrapped.
  const size_t available = bytes.size() - offset - header_len;
  const size_t item = ItemSize(a.descr, what);
  size_t elements = 1;
  bool too_many = false;
  for (auto it = std::sregex_iterator(dims.begin(), dims.end(), num_re); it != std::sregex_iterator(); ++it) {
    const std::string d = it->str();
    size_t n = 0;
    const auto [ptr, ec] = std::from_chars(d.data(), d.data() + d.size(), n);
    if (ec != std::errc() || ptr != d.data() + d.size()) ThrowInput("{}: shape dimension {} is out of range", what, d);
    a.shape.push_back(n);
    if (n != 0 && elements > available / item / n) too_many = true;
    elements = too_many ? elements : elements * n;
  }
  if (a.shape.size() > 32) ThrowInput("{}: {} dimensions (NumPy allows 32)", what, a.shape.size());
  if (too_many) {
    bool any_zero = false;
    for (size_t n : a.shape) any_zero = any_zero || n == 0;
    if (!any_zero) ThrowInput("{}: truncated .npy data (the shape holds more than the {} bytes present)", what, available);
    elements = 0;
  }
  const size_t nbytes = elements * item;
  if (available < nbytes) ThrowInput("{}: truncated .npy data ({} of {} bytes)", what, available, nbytes);
  a.data.assign(bytes.begin() + offset + header_len, bytes.begin() + offset + header_len + nbytes);
  return a;
}

namespace {
constexpr time_t kNpzMemberTime = 946684800;  // 2000-01-01T00:00:00Z
}  // namespace

void WriteNpz(const std::filesystem::path& path, const std::map<std::string, NpyArray>& arrays) {
  const std::filesystem::path tmp = path.string() + ".partial";
  std::filesystem::remove(tmp);
  int err = 0;
  zip_t* zip = zip_open(tmp.c_str(), ZIP_CREATE | ZIP_TRUNCATE, &err);
  if (!zip) ThrowInput("{}: cannot create archive (libzip error {})", path.string(), err);
  std::vector<std::string> buffers;
  buffers.reserve(arrays.size());
  for (const auto& [name, array] : arrays) {
    buffers.push_back(EncodeNpy(array));
    zip_source_t* src = zip_source_buffer(zip, buffers.back().data(), buffers.back().size(), 0);
    const std::string member = name + ".npy";
    zip_int64_t idx = src ? zip_file_add(zip, member.c_str(), src, ZIP_FL_OVERWRITE | ZIP_FL_ENC_UTF_8) : -1;
    if (idx < 0) {
      if (src) zip_source_free(src);
      zip_discard(zip);
      ThrowInput("{}: cannot add {} to archive", path.string(), member);
    }
    zip_set_file_compression(zip, idx, ZIP_CM_STORE, 0);
    // A fixed member time: the same arrays give the same bytes (exports can be compared and checksummed).
    zip_file_set_mtime(zip, static_cast<zip_uint64_t>(idx), kNpzMemberTime, 0);
  }
  if (zip_close(zip) != 0) {
    const std::string msg = zip_strerror(zip);
    zip_discard(zip);
    std::filesystem::remove(tmp);
    ThrowInput("{}: cannot write archive: {}", path.string(), msg);
  }
  std::filesystem::rename(tmp, path);
}

std::map<std::string, NpyArray> ReadNpz(const std::filesystem::path& path) {
  ExpectFile(path, ".npz archive");
  int err = 0;
  // Owned from here on: every refusal below (a member that does not decode included) frees the archive
  // and its file descriptor (the fuzzer found the leak of the early versions).
  std::unique_ptr<zip_t, void (*)(zip_t*)> zip(zip_open(path.c_str(), ZIP_RDONLY, &err), zip_discard);
  if (!zip) {
    zip_error_t ze;
    zip_error_init_with_code(&ze, err);
    const std::string msg = zip_error_strerror(&ze);
    zip_error_fini(&ze);
    ThrowInput("{}: cannot open as .npz: {}", path.string(), msg);
  }
  std::map<std::string, NpyArray> out;
  const zip_int64_t n = zip_get_num_entries(zip.get(), 0);
  for (zip_int64_t i = 0; i < n; ++i) {
    zip_stat_t st;
    if (zip_stat_index(zip.get(), i, 0, &st) != 0) continue;
    const zip_uint64_t need = ZIP_STAT_NAME | ZIP_STAT_SIZE | ZIP_STAT_COMP_SIZE | ZIP_STAT_COMP_METHOD;
    if ((st.valid & need) != need || !st.name)
      ThrowInput("{}: member {} has no name or size in the archive's directory", path.string(), i);
    // The directory's sizes are checked before anything is allocated: deflate expands at most 1032:1, and a
    // stored member is as large as its data.
    if ((st.comp_method == ZIP_CM_STORE && st.size != st.comp_size) || st.size > st.comp_size * 1032 + 1024)
      ThrowInput("{}: member {} claims {} bytes from {} stored: a damaged archive", path.string(), st.name, st.size,
                 st.comp_size);
    std::string name = st.name;
    std::unique_ptr<zip_file_t, int (*)(zip_file_t*)> f(zip_fopen_index(zip.get(), i, 0), zip_fclose);
    if (!f) ThrowInput("{}: cannot read member {}", path.string(), name);
    std::string bytes(st.size, '\0');
    const zip_int64_t got = zip_fread(f.get(), bytes.data(), st.size);
    if (got != static_cast<zip_int64_t>(st.size)) ThrowInput("{}: member {} is truncated", path.string(), name);
    if (name.size() > 4 && name.ends_with(".npy")) name.resize(name.size() - 4);
    out[name] = DecodeNpy(bytes, path.string() + ":" + st.name);
  }
  return out;
}

}  // namespace handrig
