// The multi-host messaging (capture/record/node_protocol.h), the [[hosts]] rig config, and a node service in
// this process answering real ZeroMQ requests: versions, one controller at a time, unreachable and wrong nodes.
#include <catch2/catch.hpp>
#include <chrono>
#include <thread>

#include "capture/record/controller.h"
#include "capture/record/node.h"
#include "capture/record/node_protocol.h"
#include "capture/record/rig_config.h"
#include "core/error.h"
#include "tests/test_util.h"

using namespace handrig;
namespace fs = std::filesystem;

namespace {

const char* kTwoHosts = R"([rig]
name = "two"
sync = "software"
fps = 30
[disk]
min_free_mb = 1
max_used_percent = 100
[defaults]
backend = "synthetic"
width = 64
height = 48
[[hosts]]
name = "left"
address = "127.0.0.2:7001"
[[hosts]]
name = "right"
address = "127.0.0.3:7001"
[[cameras]]
name = "l"
count = 2
host = "left"
[[cameras]]
name = "r"
host = "right"
)";

// A node service on a free loopback port in this process, stopped (and joined) on destruction.
class InProcessNode {
 public:
  explicit InProcessNode(const fs::path& root, const std::string& address = "127.0.0.2") {
    NodeOptions o;
    o.listen = address + ":0";
    o.root = root;
    o.name = "inproc";
    o.ready_file = root / "ready";
    o.insecure = true;
    o.stop = &stop_;
    fs::create_directories(root);
    thread_ = std::thread([o] { RunNodeService(o); });
    for (int i = 0; i < 200 && !fs::exists(root / "ready"); ++i)
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    REQUIRE(fs::exists(root / "ready"));
    endpoint_ = test::ReadFile(root / "ready");
    endpoint_.erase(endpoint_.find_last_not_of("\n") + 1);
  }
  ~InProcessNode() {
    stop_ = true;
    thread_.join();
  }
  const std::string& endpoint() const { return endpoint_; }  // tcp://127.0.0.2:PORT
  std::string address() const { return endpoint_.substr(6); }

 private:
  std::atomic<bool> stop_{false};
  std::thread thread_;
  std::string endpoint_;
};

}  // namespace

TEST_CASE("node protocol: a message of another version is refused naming both versions", "[node_protocol]") {
  nlohmann::json m = NodeMessage("hello");
  CHECK(m["protocol"] == kNodeProtocol);
  CHECK_NOTHROW(CheckProtocol(m, "host 'a'"));
  m["protocol"] = kNodeProtocol + 1;
  m["version"] = "9.9.9";
  try {
    CheckProtocol(m, "host 'a'");
    FAIL("accepted another protocol");
  } catch (const InputError& e) {
    const std::string what = e.what();
    CHECK(what.find("host 'a'") != std::string::npos);
    CHECK(what.find(std::to_string(kNodeProtocol + 1)) != std::string::npos);
    CHECK(what.find("9.9.9") != std::string::npos);
    CHECK(what.find(HandrigVersion()) != std::string::npos);
  }
  CHECK_THROWS_AS(CheckProtocol(nlohmann::json{{"type", "hello"}}, "x"), InputError);
  CHECK(TcpEndpoint("127.0.0.2:7001") == "tcp://127.0.0.2:7001");
  CHECK(TcpEndpoint("10.0.0.1:0", true) == "tcp://10.0.0.1:*");
  CHECK_THROWS_AS(TcpEndpoint("10.0.0.1:0"), InputError);
  CHECK_THROWS_AS(TcpEndpoint("10.0.0.1"), InputError);
  CHECK_THROWS_AS(TcpEndpoint("10.0.0.1:99999"), InputError);
  // Where a rig or a node may go without keys: loopback only.
  CHECK(IsLoopbackHost("127.0.0.2:7001"));
  CHECK(IsLoopbackHost("localhost:7001"));
  CHECK(IsLoopbackHost("[::1]:7001"));
  CHECK_FALSE(IsLoopbackHost("127.0.0.256:7001"));
  CHECK_FALSE(IsLoopbackHost("127.1:7001"));
  CHECK_FALSE(IsLoopbackHost("127.0.0.1.example.com:7001"));
  CHECK_FALSE(IsLoopbackHost("0.0.0.0:7001"));
  CHECK_FALSE(IsLoopbackHost("10.0.0.1:7001"));
  CHECK_FALSE(IsLoopbackHost("*:7001"));
}

TEST_CASE("clock filter: the shortest round trip of the window gives the offset", "[node_protocol]") {
  // The node's clock is 5 ms ahead. Symmetric 100 us legs give the offset exactly; a sample whose reply
  // queued 3 ms on the way back is skewed by 1.5 ms and must lose to the short one.
  const int64_t off = 5'000'000;
  auto sample = [&](int64_t t0, int64_t out_ns, int64_t back_ns) {
    ClockSample s;
    s.t0 = t0;
    s.t1 = t0 + out_ns + off;
    s.t2 = s.t1 + 20'000;
    s.t3 = s.t2 - off + back_ns;
    return s;
  };
  const ClockSample good = sample(1'000'000'000, 100'000, 100'000);
  CHECK(good.offset_ns() == off);
  CHECK(good.rtt_ns() == 200'000);
  const ClockSample queued = sample(1'250'000'000, 100'000, 3'100'000);
  CHECK(queued.offset_ns() == off - 1'500'000);
  ClockFilter filter(4'000'000'000);
  filter.Add(queued);
  CHECK(filter.best().offset_ns() == off - 1'500'000);
  filter.Add(good);
  CHECK(filter.best().offset_ns() == off);
  // Past the window the old good sample is gone: the filter follows a drifting clock.
  filter.Add(sample(9'000'000'000, 400'000, 400'000));
  CHECK(filter.size() == 1);
  CHECK(filter.best().rtt_ns() == 800'000);
}

TEST_CASE("rig config: [[hosts]] and host per camera or count group, checked", "[node_protocol]") {
  test::TempDir dir;
  test::WriteFile(dir / "rig.toml", kTwoHosts);
  const RigConfig rig = ReadRigConfig(dir / "rig.toml");
  REQUIRE(rig.hosts.size() == 2);
  REQUIRE(rig.cameras.size() == 3);
  CHECK(rig.cameras[0].host == "left");
  CHECK(rig.cameras[1].host == "left");
  CHECK(rig.cameras[2].host == "right");
  // The part a node records: its cameras only, no hosts; and the message round trip.
  const RigConfig left = HostRig(rig, "left");
  CHECK(left.cameras.size() == 2);
  CHECK_FALSE(left.multi_host());
  const RigConfig back = RigFromJson(RigToJson(rig));
  CHECK(back.cameras.size() == 3);
  CHECK(back.hosts[0].address == "127.0.0.2:7001");
  CHECK(back.cameras[2].host == "right");
  nlohmann::json other = RigToJson(rig);
  other["schema"] = kRigConfigSchema + 1;
  CHECK_THROWS_WITH(RigFromJson(other), Catch::Contains("schema"));

  auto refused = [&](const std::string& text, const std::string& needle) {
    test::WriteFile(dir / "bad.toml", text);
    try {
      ReadRigConfig(dir / "bad.toml");
      FAIL("accepted: " << needle);
    } catch (const InputError& e) {
      INFO(e.what());
      CHECK(std::string(e.what()).find(needle) != std::string::npos);
    }
  };
  std::string t = kTwoHosts;
  refused(std::string(t).replace(t.find("host = \"right\""), 14, "host = \"middle\""),
          "camera 'r': host 'middle' is not one of the [[hosts]]");
  refused(std::string(t).replace(t.find("address = \"127.0.0.3:7001\""), 26, "address = \"127.0.0.2:7001\""),
          "host 'right': address 127.0.0.2:7001 is used by another host");
  refused(std::string(t).replace(t.find("address = \"127.0.0.3:7001\""), 26, "address = \"127.0.0.3\""),
          "host 'right': address '127.0.0.3' is not ADDR:PORT");
  refused(std::string(t).replace(t.find("host = \"right\"\n"), 15, ""), "camera 'r': host is required");
  refused(std::string(t) + "[[hosts]]\nname = \"left\"\naddress = \"127.0.0.9:1\"\n",
          "host 'left': name appears twice");
  refused(std::string(t) + "[[hosts]]\nname = \"third\"\naddress = \"127.0.0.9:1\"\ndisk = 1\n",
          "host 'third': unknown key 'disk'");
  // A node keeps its parts under its own --root: the rig does not choose a folder there.
  refused(
      std::string(t).replace(t.find("address = \"127.0.0.3:7001\""), 26, "address = \"127.0.0.3:7001\"\nroot = \"/\""),
      "host 'right'.root: '/': a node keeps its parts under its own --root only");
  // Over a network, keys are required; with keys, every host has one and the controller its own.
  refused(std::string(t).replace(t.find("address = \"127.0.0.3:7001\""), 26, "address = \"10.0.0.3:7001\""),
          "host 'right': address 10.0.0.3:7001 is not a loopback address and the rig has no keys");
  {
    const CurveKeyPair k = MakeCurveKeyPair();
    WriteKeyPair(dir / "node.key", k, "node");
    WriteKeyPair(dir / "ctl.key", MakeCurveKeyPair(), "ctl");
    const std::string keyed = std::string(t).replace(t.find("address = \"127.0.0.2:7001\""), 26,
                                                     "address = \"10.0.0.2:7001\"\npublic_key = \"node.key.pub\"");
    refused(keyed, "host 'right': public_key is required when the rig uses keys");
    std::string both = keyed;
    both.replace(both.find("address = \"127.0.0.3:7001\""), 26,
                 "address = \"10.0.0.3:7001\"\npublic_key = \"node.key.pub\"");
    refused(both, "security.controller_key: required when hosts have keys");
    test::WriteFile(dir / "keyed.toml", "[security]\ncontroller_key = \"ctl.key\"\n" + both);
    const RigConfig secured = ReadRigConfig(dir / "keyed.toml");
    CHECK(secured.hosts[0].public_key == k.public_key);
    CHECK(secured.controller_key == (dir / "ctl.key").string());
    // The message round trip keeps the keys (take.json: a later gather connects the same way); a node's part
    // has neither.
    const RigConfig again = RigFromJson(RigToJson(secured));
    CHECK(again.hosts[1].public_key == k.public_key);
    CHECK(again.controller_key == secured.controller_key);
    CHECK(RigToJson(HostRig(secured, "left")).dump().find("ctl.key") == std::string::npos);
    refused("[security]\ncontroller_key = \"ctl.key\"\n" +
                std::string(both).replace(both.find("node.key.pub"), 12, "missing.pub"),
            "public_key");
  }
  // host without [[hosts]]
  const std::string single = "[rig]\nname = \"s\"\n[[cameras]]\nname = \"c\"\nbackend = \"synthetic\"\nhost = \"x\"\n";
  refused(single, "camera 'c': host 'x' but the config has no [[hosts]]");
}

TEST_CASE("a node serves one controller at a time and refuses a second clearly", "[node_protocol]") {
  test::TempDir dir;
  InProcessNode node(dir / "node");
  zmq::context_t context;
  ControllerCredentials one = NewControllerCredentials(std::nullopt), two = NewControllerCredentials(std::nullopt);
  one.name = "ctl-one";
  two.name = "ctl-two";
  CHECK(one.token.size() == 32);
  CHECK(one.token != two.token);
  NodeClient first(context, node.endpoint(), one, "");
  NodeClient second(context, node.endpoint(), two, "");
  const auto hello = first.Call(NodeMessage("hello"), 2000, "node");
  REQUIRE(hello);
  CHECK(hello->body["ok"] == true);
  CHECK(hello->body["version"] == HandrigVersion());
  CHECK(hello->body["schema"] == kRigConfigSchema);
  CHECK(hello->body["clock"].contains("source"));
  CHECK(hello->body["secure"] == false);
  const auto refused = second.Call(NodeMessage("hello"), 2000, "node");
  REQUIRE(refused);
  CHECK(refused->body["ok"] == false);
  const std::string why = refused->body["error"];
  CHECK(why.find("busy") != std::string::npos);
  CHECK(why.find("ctl-one") != std::string::npos);
  // The busy reply names the other controller but carries nothing that grants control.
  CHECK(refused->body.dump().find(one.token) == std::string::npos);
  // The second controller's other requests are refused too, also with the first's name; the first's are served.
  const auto status2 = second.Call(NodeMessage("status"), 2000, "node");
  REQUIRE(status2);
  CHECK(status2->body["ok"] == false);
  ControllerCredentials impostor = two;
  impostor.token = one.name;
  NodeClient third(context, node.endpoint(), impostor, "");
  nlohmann::json stop = NodeMessage("stop");
  const auto stopped = third.Call(stop, 2000, "node");
  REQUIRE(stopped);
  CHECK(stopped->body["ok"] == false);
  const auto status1 = first.Call(NodeMessage("status"), 2000, "node");
  REQUIRE(status1);
  CHECK(status1->body["state"] == "idle");
  CHECK(status1->body["t1"].get<int64_t>() > 0);
  // After bye the node takes the other controller.
  REQUIRE(first.Call(NodeMessage("bye"), 2000, "node"));
  const auto hello2 = second.Call(NodeMessage("hello"), 2000, "node");
  REQUIRE(hello2);
  CHECK(hello2->body["ok"] == true);
  // A file outside the session part is not served.
  nlohmann::json fetch = NodeMessage("fetch");
  fetch["session"] = "s1";
  fetch["path"] = "../ready";
  fetch["offset"] = 0;
  fetch["length"] = 10;
  const auto outside = second.Call(fetch, 2000, "node");
  REQUIRE(outside);
  CHECK(outside->body["ok"] == false);
}

TEST_CASE("check: a node address that does not answer and a node of another version are named", "[node_protocol]") {
  test::TempDir dir;
  InProcessNode good(dir / "good", "127.0.0.2");
  // A node of another handrig: a real ZeroMQ peer answering hello with protocol 99.
  zmq::context_t context;
  zmq::socket_t fake(context, zmq::socket_type::router);
  fake.set(zmq::sockopt::linger, 0);
  fake.bind("tcp://127.0.0.3:*");
  const std::string fake_endpoint = fake.get(zmq::sockopt::last_endpoint);
  std::atomic<bool> stop{false};
  std::thread fake_thread([&] {
    while (!stop) {
      zmq::pollitem_t in{fake.handle(), 0, ZMQ_POLLIN, 0};
      if (PollOrSignal(&in, 1, std::chrono::milliseconds(20)) <= 0) continue;
      zmq::message_t id, body;
      if (!fake.recv(id) || !fake.recv(body)) continue;
      const auto req = nlohmann::json::parse(body.to_string());
      // Answers only requests that parse: the test sends good ones.
      const nlohmann::json reply = {{"protocol", 99}, {"version", "7.0.0"}, {"seq", req["seq"]}, {"ok", true}};
      fake.send(id, zmq::send_flags::sndmore);
      fake.send(zmq::buffer(reply.dump()), zmq::send_flags::none);
    }
  });
  struct Join {
    std::atomic<bool>& stop;
    std::thread& t;
    ~Join() {
      stop = true;
      t.join();
    }
  } join{stop, fake_thread};

  RigConfig rig;
  rig.name = "check";
  rig.disk.min_free_mb = 1;
  rig.disk.max_used_percent = 100;
  rig.hosts = {{"good", good.address(), ""}, {"old", fake_endpoint.substr(6), ""}, {"gone", "127.0.0.4:9", ""}};
  for (const std::string h : {"good", "old", "gone"}) {
    CameraSettings c;
    c.name = "cam_" + h;
    c.backend = "synthetic";
    c.width = 64;
    c.height = 48;
    c.host = h;
    rig.cameras.push_back(c);
  }
  const auto t0 = std::chrono::steady_clock::now();
  try {
    CheckRigNodes(rig, "", 1000);
    FAIL("a rig with a silent and an old node passed the check");
  } catch (const InputError& e) {
    const std::string what = e.what();
    INFO(what);
    CHECK(what.find("nothing started") != std::string::npos);
    CHECK(what.find("host 'gone' (127.0.0.4:9): does not answer") != std::string::npos);
    CHECK(what.find("host 'old'") != std::string::npos);
    CHECK(what.find("protocol 99 (handrig 7.0.0)") != std::string::npos);
    CHECK(what.find("host 'good'") == std::string::npos);
  }
  CHECK(std::chrono::steady_clock::now() - t0 < std::chrono::seconds(8));
  // The good node alone passes, its camera opened.
  RigConfig only_good = rig;
  only_good.hosts.resize(1);
  only_good.cameras.resize(1);
  const nlohmann::json nodes = CheckRigNodes(only_good, "", 1000);
  CHECK(nodes["good"]["prepare"]["cameras"] == 1);
}

namespace {

// The node's handler without a socket or cameras: a recorder that arms at once and runs until stopped.
NodeBackend FakeBackend() {
  NodeBackend b;
  b.record = [](const RigConfig&, const RecordOptions& o) {
    if (o.on_armed) o.on_armed();
    while (!o.stop->load()) std::this_thread::sleep_for(std::chrono::milliseconds(5));
    RecordResult r;
    r.stop_reason = "signal";
    return r;
  };
  b.open_camera = [](const CameraSettings& c) {
    if (c.backend != "synthetic") ThrowInput("camera '{}': not here", c.name);
  };
  b.clock_info = [] { return nlohmann::json{{"source", "none"}}; };
  return b;
}

nlohmann::json Answer(NodeHandler& h, const std::string& key, const std::string& text) {
  const NodeWireReply r = h.Handle(key, {text}, 1);
  const nlohmann::json j = nlohmann::json::parse(r.head);  // always JSON, always an object
  REQUIRE(j.is_object());
  CHECK(j["protocol"] == kNodeProtocol);
  return j;
}

nlohmann::json Req(const std::string& type, const std::string& token, nlohmann::json extra = nlohmann::json::object()) {
  nlohmann::json m = {{"protocol", kNodeProtocol}, {"type", type}, {"controller", token}, {"seq", 1}};
  for (const auto& [k, v] : extra.items()) m[k] = v;
  return m;
}

}  // namespace

TEST_CASE("node handler: every malformed or mistyped request is answered with an error, never an exception",
          "[node_protocol][hostile]") {
  test::TempDir dir;
  fs::create_directories(dir / "root");
  NodeOptions o;
  o.listen = "127.0.0.2:0";
  o.root = dir / "root";
  o.name = "h";
  o.insecure = true;
  NodeHandler h(o, FakeBackend());
  const std::string token = "00112233445566778899aabbccddeeff";
  for (const std::string text : {std::string("\xff"), std::string(), std::string("null"), std::string("{\"type\": 5}"),
                                 std::string("{\"protocol\": 2, \"type\": 5}"),
                                 std::string("{\"protocol\": 2, \"type\": \"hello\", \"controller\": 5}"),
                                 std::string("{\"protocol\": 2, \"type\": \"hello\", \"controller\": \"x\"}"),
                                 std::string("{\"protocol\": 2, \"type\": \"status\", \"controller\": {}}"),
                                 std::string("{\"protocol\": 1, \"type\": \"hello\", \"version\": 7}"),
                                 std::string("{\"protocol\": 2, \"type\": \"nope\"}"), std::string(100, '{')}) {
    INFO(text);
    const nlohmann::json r = Answer(h, "", text);
    CHECK(r["ok"] == false);
    CHECK(r["error"].get<std::string>().rfind("node 'h':", 0) == 0);
  }
  // Two frames, or none.
  CHECK(nlohmann::json::parse(h.Handle("", {"{}", "{}"}, 1).head)["ok"] == false);
  CHECK(nlohmann::json::parse(h.Handle("", {}, 1).head)["ok"] == false);
  // A controller: hello, then a take whose every field is checked.
  REQUIRE(Answer(h, "", Req("hello", token).dump())["ok"] == true);
  RigConfig rig;
  rig.name = "h";
  rig.disk.min_free_mb = 0;
  CameraSettings c;
  c.name = "c0";
  c.backend = "synthetic";
  c.width = 64;
  c.height = 48;
  rig.cameras = {c};
  const nlohmann::json rig_j = RigToJson(rig);
  for (const auto& [field, value] : std::vector<std::pair<std::string, nlohmann::json>>{{"session", 5},
                                                                                        {"session", "../x"},
                                                                                        {"duration_s", -1},
                                                                                        {"duration_s", "1"},
                                                                                        {"frames", 1.5},
                                                                                        {"frames", -3},
                                                                                        {"category", 7},
                                                                                        {"root", "/"}}) {
    INFO(field << " = " << value.dump());
    nlohmann::json arm = Req("arm", token, {{"rig", rig_j}, {"session", "t1"}});
    arm[field] = value;
    CHECK(Answer(h, "", arm.dump())["ok"] == false);
  }
  nlohmann::json bad_rig = rig_j;
  bad_rig["cameras"][0]["width"] = 1e300;
  CHECK(Answer(h, "", Req("prepare", token, {{"rig", bad_rig}, {"session", ""}}).dump())["ok"] == false);
  bad_rig = rig_j;
  bad_rig["cameras"][0]["replay_paced"] = "yes";
  CHECK(Answer(h, "", Req("prepare", token, {{"rig", bad_rig}, {"session", ""}}).dump())["ok"] == false);
  const nlohmann::json prepared = Answer(h, "", Req("prepare", token, {{"rig", rig_j}, {"session", ""}}).dump());
  CHECK(prepared["ok"] == true);
  // A take, stopped by its controller: the node says who stopped it.
  REQUIRE(Answer(h, "", Req("arm", token, {{"rig", rig_j}, {"session", "t1"}}).dump())["ok"] == true);
  CHECK(Answer(h, "", Req("start", token, {{"start_at_ns", -1}}).dump())["ok"] == false);
  CHECK(Answer(h, "", Req("start", token, {{"start_at_ns", 5}}).dump())["ok"] == true);
  CHECK(Answer(h, "", Req("start", token, {{"start_at_ns", 6}}).dump())["ok"] == false);  // started already
  // Someone else, with the same key (insecure: none) but not the token, cannot stop it.
  CHECK(Answer(h, "", Req("stop", "ffeeddccbbaa99887766554433221100").dump())["ok"] == false);
  CHECK(Answer(h, "other-key", Req("stop", token).dump())["ok"] == false);
  nlohmann::json status;
  for (int i = 0; i < 200; ++i) {
    status = Answer(h, "", Req("status", token).dump());
    if (status["state"] != "arming") break;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  CHECK(status["state"] == "recording");
  REQUIRE(Answer(h, "", Req("stop", token, {{"reason", "done"}}).dump())["ok"] == true);
  for (int i = 0; i < 200; ++i) {
    status = Answer(h, "", Req("status", token).dump());
    if (status["state"] == "stopped") break;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  CHECK(status["state"] == "stopped");
  CHECK(status["stopped_by"] == "controller");
  // A take stopped by a signal on the node says so.
  REQUIRE(Answer(h, "", Req("arm", token, {{"rig", rig_j}, {"session", "t2"}}).dump())["ok"] == true);
  h.StopForSignal();
  for (int i = 0; i < 200; ++i) {
    status = Answer(h, "", Req("status", token).dump());
    if (status["state"] == "stopped") break;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  CHECK(status["stopped_by"] == "signal");
}
