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
root = "/data/right"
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
  CHECK(rig.hosts[1].root == "/data/right");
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
  refused(std::string(t).replace(t.find("root = \"/data/right\""), 20, "disk = 1"), "host 'right': unknown key 'disk'");
  // host without [[hosts]]
  const std::string single = "[rig]\nname = \"s\"\n[[cameras]]\nname = \"c\"\nbackend = \"synthetic\"\nhost = \"x\"\n";
  refused(single, "camera 'c': host 'x' but the config has no [[hosts]]");
}

TEST_CASE("a node serves one controller at a time and refuses a second clearly", "[node_protocol]") {
  test::TempDir dir;
  InProcessNode node(dir / "node");
  zmq::context_t context;
  NodeClient first(context, node.endpoint(), "ctl-one");
  NodeClient second(context, node.endpoint(), "ctl-two");
  const auto hello = first.Call(NodeMessage("hello"), 2000, "node");
  REQUIRE(hello);
  CHECK(hello->body["ok"] == true);
  CHECK(hello->body["version"] == HandrigVersion());
  CHECK(hello->body["schema"] == kRigConfigSchema);
  CHECK(hello->body["clock"].contains("source"));
  const auto refused = second.Call(NodeMessage("hello"), 2000, "node");
  REQUIRE(refused);
  CHECK(refused->body["ok"] == false);
  const std::string why = refused->body["error"];
  CHECK(why.find("busy") != std::string::npos);
  CHECK(why.find("ctl-one") != std::string::npos);
  // The second controller's other requests are refused too; the first's are served.
  const auto status2 = second.Call(NodeMessage("status"), 2000, "node");
  REQUIRE(status2);
  CHECK(status2->body["ok"] == false);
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
