// A capture node on a hostile network, with real node and controller processes and real ZeroMQ over
// 127.0.0.x: random bytes, malformed and mistyped messages, negative and huge fetch lengths, paths out of the
// root, unknown keys, a third party that tries to stop a take, a frozen controller, a --root that is not a
// writable folder. After each, the node still serves and a legitimate controller records.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/mount.h>
#include <sys/socket.h>
#include <sys/stat.h>

#include <catch2/catch.hpp>
#include <nlohmann/json.hpp>
#include <random>
#include <regex>
#include <zmq.hpp>

#include "capture/record/node_protocol.h"
#include "capture/session_layout.h"
#include "core/catalog.h"
#include "tests/record/multihost_util.h"
#include "tests/test_util.h"

using namespace handrig;
using namespace handrig::mh;
namespace fs = std::filesystem;
using namespace std::chrono_literals;

namespace {

// Bytes straight onto the node's TCP port (no ZeroMQ on this side).
void SendRawTcp(const std::string& address, const std::string& bytes) {
  const size_t colon = address.rfind(':');
  sockaddr_in sa{};
  sa.sin_family = AF_INET;
  sa.sin_port = htons(static_cast<uint16_t>(std::stoi(address.substr(colon + 1))));
  REQUIRE(inet_pton(AF_INET, address.substr(0, colon).c_str(), &sa.sin_addr) == 1);
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  REQUIRE(fd >= 0);
  if (connect(fd, reinterpret_cast<sockaddr*>(&sa), sizeof(sa)) == 0) {
    (void)!write(fd, bytes.data(), bytes.size());
    std::this_thread::sleep_for(50ms);
  }
  close(fd);
}

std::string RandomBytes(std::mt19937& rng, size_t n) {
  std::string s(n, '\0');
  for (auto& c : s) c = static_cast<char>(rng() & 0xff);
  return s;
}

// A ZeroMQ peer that sends whatever frames it is given (CURVE with `key` to a node of `node_key`, or plain).
class RawPeer {
 public:
  RawPeer(zmq::context_t& context, const std::string& address, const std::optional<CurveKeyPair>& key = {},
          const std::string& node_key = "")
      : socket_(context, zmq::socket_type::dealer) {
    socket_.set(zmq::sockopt::linger, 0);
    if (key) {
      socket_.set(zmq::sockopt::curve_serverkey, node_key);
      socket_.set(zmq::sockopt::curve_publickey, key->public_key);
      socket_.set(zmq::sockopt::curve_secretkey, key->secret_key);
    }
    socket_.connect("tcp://" + address);
  }
  void Send(const std::vector<std::string>& frames) {
    for (size_t i = 0; i < frames.size(); ++i)
      socket_.send(zmq::buffer(frames[i]), i + 1 < frames.size() ? zmq::send_flags::sndmore : zmq::send_flags::none);
  }
  // The reply's JSON frame and any bytes after it; nullopt when none comes within the timeout.
  std::optional<std::pair<nlohmann::json, std::string>> Recv(std::chrono::milliseconds timeout = 3000ms) {
    zmq::pollitem_t in{socket_.handle(), 0, ZMQ_POLLIN, 0};
    if (zmq::poll(&in, 1, timeout) <= 0) return std::nullopt;
    zmq::message_t head;
    REQUIRE(socket_.recv(head));
    std::string data;
    bool more = head.more();
    while (more) {
      zmq::message_t part;
      REQUIRE(socket_.recv(part));
      data.append(static_cast<const char*>(part.data()), part.size());
      more = part.more();
    }
    nlohmann::json j = nlohmann::json::parse(head.to_string(), nullptr, false);
    REQUIRE_FALSE(j.is_discarded());
    return std::make_pair(j, data);
  }
  std::optional<std::pair<nlohmann::json, std::string>> Ask(const std::string& text) {
    Send({text});
    return Recv();
  }
  std::optional<std::pair<nlohmann::json, std::string>> Ask(nlohmann::json message) {
    message["protocol"] = kNodeProtocol;
    message["seq"] = ++seq_;
    return Ask(message.dump());
  }

 private:
  zmq::socket_t socket_;
  int64_t seq_ = 0;
};

nlohmann::json Msg(const std::string& type, const std::string& token) {
  return {{"type", type}, {"controller", token}, {"controller_name", "attacker"}};
}

std::string Refused(const std::optional<std::pair<nlohmann::json, std::string>>& reply) {
  REQUIRE(reply);
  INFO(reply->first.dump());
  CHECK(reply->first["ok"] == false);
  CHECK(reply->second.empty());
  return reply->first.value("error", std::string());
}

int64_t SidecarRows(const fs::path& part, const std::string& camera) {
  const fs::path p = part / SidecarPath(camera, "motion", 0);
  if (!fs::exists(p)) return 0;
  int dropped = 0;
  return static_cast<int64_t>(ReadSidecar(p, &dropped).size());
}

// One take of `seconds` with the rig in dir/rig.toml; returns the controller's exit status.
int RecordTake(const test::TempDir& dir, const std::string& session, double seconds, std::string* log) {
  fs::remove_all(dir / "take");
  Process controller(RecordArgs(dir, session, seconds), dir / (session + ".log"));
  const int rc = controller.Wait(90s);
  *log = test::ReadFile(dir / (session + ".log"));
  return rc;
}

}  // namespace

TEST_CASE("a node keeps serving through random bytes and malformed, mistyped and hostile messages",
          "[multihost][hostile]") {
  test::TempDir dir;
  auto nodes = MakeNodes(dir, {"ha"});
  Node& node = nodes[0];
  node.Start(dir.path());
  // What an attacker would like to read: a file outside the root, linked from inside a part; a part that is a
  // link to /; a FIFO (a reader would hang on it).
  fs::create_directories(node.root / "s1" / "sub");
  test::WriteFile(node.root / "s1" / "a.txt", "0123456789");
  test::WriteFile(dir / "secret.txt", "the secret");
  fs::create_symlink(dir / "secret.txt", node.root / "s1" / "link");
  fs::create_symlink(dir.path(), node.root / "s1" / "sub" / "up");
  fs::create_symlink("/", node.root / "evil");
  REQUIRE(mkfifo((node.root / "s1" / "fifo").c_str(), 0600) == 0);

  // Random bytes and a ZeroMQ greeting that announces a huge frame, straight onto the port.
  std::mt19937 rng(19);
  for (int i = 0; i < 20; ++i) SendRawTcp(node.address, RandomBytes(rng, 1 + rng() % 4096));
  std::string greeting("\xff\0\0\0\0\0\0\0\x01\x7f", 10);
  greeting += std::string("\x03\x01NULL", 6) + std::string(44, '\0') + "\x06\xff\xff\xff\xff\xff\xff\xff\xff";
  SendRawTcp(node.address, greeting);
  REQUIRE(node.process->Alive());

  zmq::context_t context;
  RawPeer peer(context, node.address);
  // Not JSON, not UTF-8, not an object, no protocol, mistyped fields, nesting, extra frames, unknown types.
  const std::vector<std::string> junk = {
      "\xff\xfe\x00garbage",
      "",
      "[1,2,3]",
      "{\"type\": 5}",
      "{\"protocol\": 2, \"type\": 5}",
      "{\"protocol\": \"2\", \"type\": \"hello\"}",
      "{\"protocol\": 2.5, \"type\": \"hello\"}",
      "{\"protocol\": 2, \"type\": \"hello\", \"controller\": 5}",
      "{\"protocol\": 2, \"type\": \"hello\", \"controller\": \"short\"}",
      "{\"protocol\": 2, \"type\": \"hello\", \"controller\": [\"a\"], \"seq\": \"x\"}",
      "{\"protocol\": 2, \"type\": \"\xc3\x28\"}",
      "{\"protocol\": 2, \"type\": \"fetch\", \"controller\": \"0123456789abcdef0123\", \"length\": -1}",
      "{\"protocol\": 18446744073709551615, \"type\": \"hello\"}",
      "{\"protocol\": 2, \"type\": \"shutdown\"}",
      std::string(200000, '[') + std::string(200000, ']'),
  };
  for (const auto& text : junk) {
    INFO(text.substr(0, 80));
    Refused(peer.Ask(text));
  }
  peer.Send({R"({"protocol": 2, "type": "status"})", "extra", "frames"});
  Refused(peer.Recv());
  // Larger than the node takes (1 MiB): the connection is dropped, not the node.
  peer.Send({std::string(3 << 20, 'x')});
  CHECK_FALSE(peer.Recv(1500ms));
  REQUIRE(node.process->Alive());

  // As the node's controller (a hello with a token): every field of every request is checked.
  RawPeer owner(context, node.address);
  const std::string token = "00112233445566778899aabbccddeeff";
  const auto hello = owner.Ask(Msg("hello", token));
  REQUIRE(hello);
  REQUIRE(hello->first["ok"] == true);
  auto fetch = [&](nlohmann::json extra) {
    nlohmann::json m = Msg("fetch", token);
    m["session"] = "s1";
    m["path"] = "a.txt";
    m["offset"] = 0;
    m["length"] = 4;
    for (const auto& [k, v] : extra.items()) m[k] = v;
    return owner.Ask(m);
  };
  const auto good = fetch({});
  REQUIRE(good);
  CHECK(good->first["ok"] == true);
  CHECK(good->second == "0123");
  // Lengths: negative, zero, a number that is not an integer, a string; a huge one answers the file's bytes.
  CHECK(Refused(fetch({{"length", -1}})).find("'length'") != std::string::npos);
  Refused(fetch({{"length", 0}}));
  Refused(fetch({{"length", 1.5}}));
  Refused(fetch({{"length", "4"}}));
  Refused(fetch({{"offset", -5}}));
  Refused(fetch({{"offset", 11}}));
  const auto huge = fetch({{"length", int64_t{1} << 62}});
  REQUIRE(huge);
  CHECK(huge->first["ok"] == true);
  CHECK(huge->second == "0123456789");
  // Out of the root: the wire's root, .., absolute paths, links out of the part, a part that is a link, a FIFO.
  CHECK(Refused(fetch({{"root", "/"}, {"session", "etc"}, {"path", "passwd"}})).find("root") != std::string::npos);
  Refused(fetch({{"path", "../../secret.txt"}}));
  Refused(fetch({{"path", "sub/../a.txt"}}));
  Refused(fetch({{"path", "/etc/passwd"}}));
  Refused(fetch({{"path", dir.path().string() + "/secret.txt"}}));
  CHECK(Refused(fetch({{"path", "link"}})).find("outside") != std::string::npos);
  Refused(fetch({{"path", "sub/up/secret.txt"}}));
  Refused(fetch({{"session", ".."}, {"path", "secret.txt"}}));
  Refused(fetch({{"session", "evil"}, {"path", "etc/passwd"}}));
  Refused(fetch({{"session", "s1/../.."}, {"path", "etc/passwd"}}));
  CHECK(Refused(fetch({{"path", "fifo"}})).find("not a regular file") != std::string::npos);
  Refused(fetch({{"path", std::string("a.txt\0.x", 8)}}));
  // The listing names what the recorder could have written, never a link.
  nlohmann::json list = Msg("list", token);
  list["session"] = "s1";
  const auto listed = owner.Ask(list);
  REQUIRE(listed);
  REQUIRE(listed->first["ok"] == true);
  for (const auto& f : listed->first["files"]) {
    CHECK(f["path"] != "link");
    CHECK(f["path"] != "fifo");
    CHECK(f["path"].get<std::string>().find("up") == std::string::npos);
  }
  list["session"] = "evil";
  Refused(owner.Ask(list));
  // Mistyped rigs and take fields.
  for (const nlohmann::json& rig : {nlohmann::json(5), nlohmann::json::object(), nlohmann::json{{"schema", "2"}},
                                    nlohmann::json{{"schema", 2}, {"cameras", 7}}}) {
    nlohmann::json m = Msg("prepare", token);
    m["session"] = "";
    m["rig"] = rig;
    Refused(owner.Ask(m));
    m["type"] = "arm";
    m["session"] = "x";
    Refused(owner.Ask(m));
  }
  nlohmann::json start = Msg("start", token);
  start["start_at_ns"] = "soon";
  Refused(owner.Ask(start));
  nlohmann::json stop = Msg("stop", token);
  stop["reason"] = 5;
  Refused(owner.Ask(stop));
  REQUIRE(owner.Ask(Msg("bye", token)));
  REQUIRE(node.process->Alive());

  // A controller records afterwards: every group complete.
  test::WriteFile(dir / "rig.toml", RigText(nodes, 2, "ffv1", 10));
  std::string log;
  const int rc = RecordTake(dir, "after", 1, &log);
  INFO(log);
  REQUIRE(rc == 0);
  const auto summary = nlohmann::json::parse(test::ReadFile(dir / "summary.json"));
  CHECK(summary["gather"]["complete_groups"] == 30);
  CHECK(summary["damaged"].empty());
  CHECK(node.process->Alive());
}

TEST_CASE("CURVE: an unknown key and a client without keys get nothing, the rig's controller records",
          "[multihost][hostile]") {
  test::TempDir dir;
  const RigKeys keys{MakeKey(dir.path(), "controller")};
  const KeyFiles stranger = MakeKey(dir.path(), "stranger");
  auto nodes = MakeNodes(dir, {"ka", "kb"}, &keys);
  for (auto& n : nodes) n.Start(dir.path());
  test::WriteFile(dir / "rig.toml", RigText(nodes, 1, "ffv1", 10, "", 160, 120, &keys));
  // The stranger's rig: the right node keys, a key the nodes do not list.
  const RigKeys stranger_keys{stranger};
  test::WriteFile(dir / "stranger.toml", RigText(nodes, 1, "ffv1", 10, "", 160, 120, &stranger_keys));
  std::string out;
  CHECK(test::Run(Exe() + " check --config " + (dir / "stranger.toml").string(), &out) == 1);
  INFO(out);
  CHECK(out.find("host 'ka'") != std::string::npos);
  CHECK(out.find("refused this controller's key") != std::string::npos);
  // A rig whose node key is wrong (the stranger's public key as ka's): the handshake fails, said so.
  std::string wrong = test::ReadFile(dir / "rig.toml");
  const std::string ka_pub = nodes[0].key->pub.string();
  wrong.replace(wrong.find(ka_pub), ka_pub.size(), stranger.pub.string());
  test::WriteFile(dir / "wrong.toml", wrong);
  CHECK(test::Run(Exe() + " check --config " + (dir / "wrong.toml").string(), &out) == 1);
  CHECK(out.find("host 'ka'") != std::string::npos);
  CHECK(out.find("host 'kb'") == std::string::npos);

  zmq::context_t context;
  // No keys at all: a valid hello goes unanswered.
  RawPeer plain(context, nodes[0].address);
  CHECK_FALSE(plain.Ask(Msg("hello", "00112233445566778899aabbccddeeff")));
  // The stranger's key, speaking CURVE correctly: refused in the handshake, nothing reaches the node's handler.
  RawPeer curve_stranger(context, nodes[0].address, ReadSecretKeyFile(stranger.secret),
                         ReadPublicKeyFile(nodes[0].key->pub));
  CHECK_FALSE(curve_stranger.Ask(Msg("hello", "00112233445566778899aabbccddeeff")));
  std::mt19937 rng(7);
  for (int i = 0; i < 10; ++i) SendRawTcp(nodes[0].address, RandomBytes(rng, 1 + rng() % 2048));
  for (auto& n : nodes) REQUIRE(n.process->Alive());
  CHECK(test::ReadFile(nodes[0].log).find("refused a client") != std::string::npos);

  // The rig's own controller.
  REQUIRE(test::Run(Exe() + " check --config " + (dir / "rig.toml").string(), &out) == 0);
  std::string log;
  const int rc = RecordTake(dir, "keyed", 1, &log);
  INFO(log);
  REQUIRE(rc == 0);
  const auto summary = nlohmann::json::parse(test::ReadFile(dir / "summary.json"));
  CHECK(summary["gather"]["complete_groups"] == 30);
  const auto take = nlohmann::json::parse(test::ReadFile(dir / "take" / "take.json"));
  CHECK(take["controller_key"] == ReadPublicKeyFile(keys.controller.pub));
  CHECK(take["nodes"]["ka"]["secure"] == true);
}

TEST_CASE("a third party with an allowed key cannot stop a take: the busy reply grants nothing",
          "[multihost][hostile]") {
  test::TempDir dir;
  const RigKeys keys{MakeKey(dir.path(), "controller")};
  const KeyFiles other = MakeKey(dir.path(), "other");
  auto nodes = MakeNodes(dir, {"ta", "tb"}, &keys);
  // Both controllers are allowed on ta: the other one is trusted to record, not to take over a running take.
  test::WriteFile(dir / "both.keys", test::ReadFile(keys.controller.pub) + test::ReadFile(other.pub));
  nodes[0].authorized = dir / "both.keys";
  for (auto& n : nodes) n.Start(dir.path());
  test::WriteFile(dir / "rig.toml", RigText(nodes, 1, "ffv1", 10, "", 160, 120, &keys));
  Process controller(RecordArgs(dir, "guarded", 4), dir / "controller.log");
  REQUIRE(WaitFor([&] { return SidecarRows(nodes[0].root / "guarded", "ta") >= 15; }, 40s));

  zmq::context_t context;
  RawPeer third(context, nodes[0].address, ReadSecretKeyFile(other.secret), ReadPublicKeyFile(nodes[0].key->pub));
  const auto busy = third.Ask(Msg("hello", "ffeeddccbbaa99887766554433221100"));
  const std::string why = Refused(busy);
  CHECK(why.find("busy") != std::string::npos);
  // No token in it (32 hex digits), nor anything else of the controller's requests.
  CHECK_FALSE(std::regex_search(busy->first.dump(), std::regex("[0-9a-f]{32}")));
  CHECK_FALSE(busy->first.contains("controller"));
  // Stop with what the busy reply shows, with nothing, with a guess: refused.
  const std::string shown = why.substr(why.find('(') + 1, why.find(',') - why.find('(') - 1);
  for (const std::string guess : {shown, std::string(), std::string("ffeeddccbbaa99887766554433221100")}) {
    nlohmann::json stop = Msg("stop", guess);
    stop["reason"] = "hijack";
    CHECK(Refused(third.Ask(stop)).find("serves another controller") != std::string::npos);
  }
  const int rc = controller.Wait(60s);
  const std::string log = test::ReadFile(dir / "controller.log");
  INFO(log);
  REQUIRE(rc == 0);
  const auto summary = nlohmann::json::parse(test::ReadFile(dir / "summary.json"));
  CHECK(summary["gather"]["complete_groups"] == 120);
  CHECK(summary["gather"]["holes"] == 0);
  CHECK(summary["damaged"].empty());
  CHECK(test::ReadFile(nodes[0].root / "guarded" / "node.json").find("hijack") == std::string::npos);
}

TEST_CASE("nodes stopped on their own (the controller frozen past the heartbeat): the take is reported damaged",
          "[multihost][hostile]") {
  test::TempDir dir;
  auto nodes = MakeNodes(dir, {"za", "zb"});
  for (auto& n : nodes) n.Start(dir.path());
  test::WriteFile(dir / "rig.toml", RigText(nodes, 1, "ffv1", 10));
  Process controller(RecordArgs(dir, "frozen", 10), dir / "controller.log");
  REQUIRE(WaitFor([&] { return SidecarRows(nodes[0].root / "frozen", "za") >= 15; }, 40s));
  controller.Signal(SIGSTOP);
  // Each node stops its part after 3 s of silence.
  const bool stopped = WaitFor(
      [&] {
        return fs::exists(nodes[0].root / "frozen" / "recording.json") &&
               fs::exists(nodes[1].root / "frozen" / "recording.json");
      },
      15s);
  controller.Signal(SIGCONT);
  REQUIRE(stopped);
  const int rc = controller.Wait(60s);
  const std::string log = test::ReadFile(dir / "controller.log");
  INFO(log);
  CHECK(rc == 1);
  CHECK(log.find("DAMAGED") != std::string::npos);
  const auto summary = nlohmann::json::parse(test::ReadFile(dir / "summary.json"));
  REQUIRE(summary["damaged"].size() == 2);
  CHECK(summary["damaged"][0].get<std::string>().find("controller silent") != std::string::npos);
  CHECK(summary["gather"]["damaged"].size() == 2);
  // Registered, flagged: the runs row and recording.json say it.
  const auto recording = nlohmann::json::parse(test::ReadFile(dir / "take" / "recording.json"));
  CHECK(recording["damaged"].size() == 2);
  Catalog catalog(dir / "c.db", OpenMode::kReadOnly);
  REQUIRE(catalog.FindSession("frozen"));
}

TEST_CASE(
    "a node's --root on a regular file, a missing or a read-only folder: it refuses at start, check names the host",
    "[multihost][hostile]") {
  test::TempDir dir;
  auto start = [&](const fs::path& root, std::string* out) {
    return test::Run(Exe() + " node --listen 127.0.0.2:0 --insecure --root " + root.string(), out);
  };
  std::string out;
  test::WriteFile(dir / "file", "x");
  CHECK(start(dir / "file", &out) == 1);
  CHECK(out.find((dir / "file").string()) != std::string::npos);
  CHECK(out.find("not a directory") != std::string::npos);
  CHECK(start(dir / "missing", &out) == 1);
  CHECK(out.find((dir / "missing").string() + ": does not exist") != std::string::npos);
  fs::create_directories(dir / "ro");
  bool mounted = false;
  if (geteuid() == 0) {
    mounted = mount("tmpfs", (dir / "ro").c_str(), "tmpfs", MS_RDONLY, "size=1m") == 0;
  } else {
    fs::permissions(dir / "ro", fs::perms::owner_read | fs::perms::owner_exec);
  }
  if (geteuid() != 0 || mounted) {
    CHECK(start(dir / "ro", &out) == 1);
    CHECK(out.find((dir / "ro").string() + ": not writable") != std::string::npos);
  } else {
    WARN("cannot mount a read-only tmpfs: the read-only root is not exercised");
  }
  if (mounted) umount2((dir / "ro").c_str(), MNT_DETACH);
  fs::permissions(dir / "ro", fs::perms::owner_all);

  // A root that goes bad after the start (its disk unmounted, replaced by a file): `check` names the host.
  auto nodes = MakeNodes(dir, {"ra", "rb"});
  for (auto& n : nodes) n.Start(dir.path());
  test::WriteFile(dir / "rig.toml", RigText(nodes, 1, "ffv1", 10));
  REQUIRE(test::Run(Exe() + " check --config " + (dir / "rig.toml").string(), &out) == 0);
  fs::rename(nodes[1].root, dir / "moved");
  test::WriteFile(nodes[1].root, "not a folder");
  CHECK(test::Run(Exe() + " check --config " + (dir / "rig.toml").string(), &out) == 1);
  INFO(out);
  CHECK(out.find("host 'rb' (" + nodes[1].address + "): --root") != std::string::npos);
  CHECK(out.find("not a directory") != std::string::npos);
  CHECK(out.find("host 'ra'") == std::string::npos);
  CHECK(out.find("camera '") == std::string::npos);
}

TEST_CASE("keys: keygen's files and modes, a node without keys or with an open secret key refuses to start",
          "[multihost][hostile]") {
  test::TempDir dir;
  const KeyFiles k = MakeKey(dir.path(), "n1");
  struct stat st {};
  REQUIRE(stat(k.secret.c_str(), &st) == 0);
  CHECK((st.st_mode & 0777) == 0600);
  REQUIRE(stat(k.pub.c_str(), &st) == 0);
  CHECK((st.st_mode & 0777) == 0644);
  const std::string pub = ReadPublicKeyFile(k.pub);
  CHECK(IsZ85Key(pub));
  CHECK(ReadSecretKeyFile(k.secret).public_key == pub);
  CHECK(test::ReadFile(k.pub).find(" n1") != std::string::npos);
  std::string out;
  // Never overwritten.
  const std::string before = test::ReadFile(k.secret);
  CHECK(test::Run(Exe() + " keygen " + k.secret.string(), &out) == 1);
  CHECK(out.find("never overwritten") != std::string::npos);
  CHECK(test::ReadFile(k.secret) == before);
  fs::create_directories(dir / "root");
  const std::string root = " --root " + (dir / "root").string();
  // No keys: refused, on any address; --insecure only on loopback.
  CHECK(test::Run(Exe() + " node --listen 0.0.0.0:0" + root, &out) == 1);
  CHECK(out.find("--key") != std::string::npos);
  CHECK(test::Run(Exe() + " node --listen 127.0.0.2:0" + root, &out) == 1);
  CHECK(test::Run(Exe() + " node --insecure --listen 0.0.0.0:0" + root, &out) == 1);
  CHECK(out.find("not a loopback address") != std::string::npos);
  // A secret key others may read: refused as OpenSSH refuses one.
  fs::permissions(k.secret,
                  fs::perms::owner_read | fs::perms::owner_write | fs::perms::group_read | fs::perms::others_read);
  CHECK(test::Run(Exe() + " node --listen 127.0.0.2:0 --key " + k.secret.string() + " --authorized-keys " +
                      k.pub.string() + root,
                  &out) == 1);
  CHECK(out.find("too open") != std::string::npos);
}
