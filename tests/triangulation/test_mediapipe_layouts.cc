// MediaPipe's result layouts as its Python and web APIs write them (samples/README.md): the Tasks API's
// visibility/presence fill, the legacy web solution, "no hands" in every layout and objects of no known layout.
#include <catch2/catch.hpp>
#include <cmath>
#include <string>

#include "core/error.h"
#include "core/skeleton.h"
#include "tests/test_util.h"
#include "triangulation/json_scan.h"
#include "triangulation/keypoint_formats.h"

namespace handrig {
namespace {

constexpr int kWidth = 1280, kHeight = 720;

ParsedView ParseText(const std::string& text, Handedness handedness = Handedness::kSubject,
                     KeypointFormat format = KeypointFormat::kAuto) {
  JsonDocument doc;
  std::string error;
  REQUIRE(doc.Parse(text, &error));
  ParseContext ctx;
  ctx.width = kWidth;
  ctx.height = kHeight;
  ctx.handedness = handedness;
  ctx.format = format;
  return ParseDetectionJson(doc, ctx);
}

std::string Sample(const std::string& name) {
  return test::ReadFile(test::SourceDir() / "tests" / "triangulation" / "samples" / name);
}

float Px(double x) { return static_cast<float>(x * kWidth - 0.5); }
float Py(double y) { return static_cast<float>(y * kHeight - 0.5); }

// Every joint of `hand` (0 left, 1 right) present with confidence `c`.
void CheckHand(const ParsedView& v, int hand, float c) {
  for (int j = 0; j < kJointsPerHand; ++j) {
    const float* p = &v.points[(hand * kJointsPerHand + j) * 3];
    INFO("hand " << hand << " joint " << j);
    REQUIRE(std::isfinite(p[0]));
    REQUIRE(std::isfinite(p[1]));
    REQUIRE(p[2] == c);
  }
}
void CheckAbsent(const ParsedView& v, int hand) {
  for (int k = 0; k < kJointsPerHand * 3; ++k) REQUIRE(std::isnan(v.points[hand * kJointsPerHand * 3 + k]));
}

TEST_CASE("mediapipe: the Tasks API's visibility/presence 0 on every landmark is the wrapper's fill", "[import]") {
  SECTION("tasks-vision for the web: the joints take the handedness score") {
    const ParsedView v = ParseText(Sample("mediapipe_tasks_web.json"));
    CHECK(v.format == KeypointFormat::kTasks);
    CHECK(v.hands == 1);
    CHECK(v.zero_confidence_hands == 1);
    CHECK(v.per_landmark_scores == 0);
    CheckAbsent(v, 0);
    CheckHand(v, 1, 0.9637305736541748f);  // "Right"
    CHECK(v.points[kJointsPerHand * 3] == Px(0.4118535281107961));
    CHECK(v.points[kJointsPerHand * 3 + 1] == Py(0.6234567890123456));
  }
  SECTION("the Python Tasks API (dataclasses.asdict): two hands, each with its own score") {
    const ParsedView v = ParseText(Sample("mediapipe_tasks_python.json"));
    CHECK(v.format == KeypointFormat::kTasks);
    CHECK(v.hands == 2);
    CHECK(v.zero_confidence_hands == 2);
    CHECK(v.per_landmark_scores == 0);
    CheckHand(v, 0, 0.9812f);
    CheckHand(v, 1, 0.9534f);
    CHECK(v.points[0] == Px(0.4118535281107961));
    CHECK(v.points[kJointsPerHand * 3] == Px(0.7009768131114009));
  }
  const std::string web = Sample("mediapipe_tasks_web.json");
  auto replace_all = [](std::string s, const std::string& from, const std::string& to) {
    for (size_t at = s.find(from); at != std::string::npos; at = s.find(from, at + to.size()))
      s.replace(at, from.size(), to);
    return s;
  };
  SECTION("visibility 0 everywhere but a measured presence: the presence is the confidence") {
    const ParsedView v = ParseText(replace_all(web, "\"presence\":0}", "\"presence\":0.875}"));
    CHECK(v.zero_confidence_hands == 0);
    CHECK(v.per_landmark_scores == kJointsPerHand);
    CheckHand(v, 1, 0.875f);
  }
  SECTION("one landmark with a non-zero visibility: the values are measurements, zeros included") {
    std::string text = web;
    text.replace(text.find("\"visibility\":0,"), 15, "\"visibility\":0.4,");
    const ParsedView v = ParseText(text);
    CHECK(v.zero_confidence_hands == 0);
    CHECK(v.per_landmark_scores == kJointsPerHand);
    CHECK(v.points[kJointsPerHand * 3 + 2] == 0.4f);
    CHECK(v.points[(kJointsPerHand + 1) * 3 + 2] == 0.0f);
  }
  SECTION("the same fill in the legacy layout: the classification score") {
    const ParsedView v =
        ParseText(replace_all(Sample("mediapipe_hands_web.json"), "\"z\":", "\"visibility\":0,\"z\":"));
    CHECK(v.zero_confidence_hands == 2);
    CheckHand(v, 0, 0.9907f);
    CheckHand(v, 1, 0.9712f);
  }
  SECTION("a hand with the fill next to one with measured visibility: each read its own way") {
    const std::string two = Sample("mediapipe_tasks_python.json");
    const size_t second = two.find("[{\"x\"", two.find("hand_landmarks") + 20);
    const std::string text =
        two.substr(0, second) + replace_all(two.substr(second), "\"visibility\": 0.0", "\"visibility\": 0.5");
    const ParsedView v = ParseText(text);
    CHECK(v.zero_confidence_hands == 1);
    CHECK(v.per_landmark_scores == kJointsPerHand);
    CheckHand(v, 0, 0.9812f);
    CheckHand(v, 1, 0.5f);
  }
}

TEST_CASE("mediapipe: the legacy web solution (@mediapipe/hands) is read like the legacy Python one", "[import]") {
  SECTION("{index, score, label}, two hands, no visibility: the hand's score") {
    const ParsedView v = ParseText(Sample("mediapipe_hands_web.json"));
    CHECK(v.format == KeypointFormat::kMediapipe);
    CHECK(v.hands == 2);
    CHECK(v.zero_confidence_hands == 0);
    CheckHand(v, 0, 0.9907f);
    CheckHand(v, 1, 0.9712f);
    CHECK(v.points[0] == Px(0.4118535281107961));
    CHECK(v.points[1] == Py(0.6234567890123456));
    CHECK(v.points[kJointsPerHand * 3] == Px(0.7009768131114009));
    CHECK(v.points[kJointsPerHand * 3 + 1] == Py(0.5823456789012345));
  }
  SECTION("--handedness mirrored exchanges the labels, as for the legacy Python solution") {
    const ParsedView v = ParseText(Sample("mediapipe_hands_web.json"), Handedness::kMirrored);
    CheckHand(v, 1, 0.9907f);
    CheckHand(v, 0, 0.9712f);
    CHECK(v.points[kJointsPerHand * 3] == Px(0.4118535281107961));
  }
  SECTION("{index, score, categoryName, displayName}") {
    const ParsedView v = ParseText(Sample("mediapipe_hands_web_category.json"));
    CHECK(v.hands == 1);
    CheckAbsent(v, 0);
    CheckHand(v, 1, 0.9712f);
  }
  SECTION("--format mediapipe reads it too") {
    CHECK(ParseText(Sample("mediapipe_hands_web.json"), Handedness::kSubject, KeypointFormat::kMediapipe).hands == 2);
  }
  SECTION("errors name the web fields") {
    std::string text = Sample("mediapipe_hands_web.json");
    const size_t at = text.find("\"x\":", text.find("\"x\":") + 1);
    text.replace(at + 4, text.find(',', at) - at - 4, "\"0.5\"");
    CHECK_THROWS_WITH(ParseText(text), Catch::Contains("multiHandLandmarks[0][1].x: expected a number"));
    std::string labels = Sample("mediapipe_hands_web.json");
    labels.replace(labels.find(",{\"index\":0"), labels.find("}]}") - labels.find(",{\"index\":0") + 1, "");
    CHECK_THROWS_WITH(ParseText(labels), Catch::Contains("multiHandedness: 1 entries for 2 hands"));
  }
}

TEST_CASE("mediapipe: an empty result is no hands in every layout", "[import]") {
  for (const std::string& text : {
           std::string("{}"),
           std::string("{\"frame\": 3, \"timestamp_ms\": 100.0}"),
           Sample("mediapipe_hands_web_no_hands.json"),
           Sample("mediapipe_hands_web_empty_lists.json"),
           Sample("mediapipe_tasks_web_no_hands.json"),
           std::string("{\"handedness\": [], \"hand_landmarks\": [], \"hand_world_landmarks\": []}"),
           std::string("{\"multi_hand_landmarks\": [], \"multi_handedness\": []}"),
           std::string("{\"multi_hand_landmarks\": null, \"multi_handedness\": null}"),
           std::string("{\"version\":1.3,\"people\":[]}"),
       }) {
    INFO(text);
    const ParsedView v = ParseText(text);
    CHECK(v.hands == 0);
    CheckAbsent(v, 0);
    CheckAbsent(v, 1);
  }
}

TEST_CASE("mediapipe: an object of no known layout is an error naming its keys", "[import]") {
  const auto refused = [](const std::string& text, const std::string& message,
                          KeypointFormat format = KeypointFormat::kAuto) {
    INFO(text);
    CHECK_THROWS_AS(ParseText(text, Handedness::kSubject, format), InputError);
    CHECK_THROWS_WITH(ParseText(text, Handedness::kSubject, format), Catch::Contains(message));
  };
  refused("{\"hands\": [{\"keypoints\": []}], \"score\": 0.9}",
          "no known detection layout: the object's keys are \"hands\", \"score\"");
  // A typo in the one key that tells the layout.
  refused("{\"frame\": 4, \"image\": {}, \"multiHandLandmark\": [[]]}",
          "the object's keys are \"frame\", \"image\", \"multiHandLandmark\"");
  // A forced format does not turn a foreign object into an empty frame either.
  refused("{\"hands\": []}", "the object's keys are \"hands\"", KeypointFormat::kTasks);
  refused("{\"hands\": []}", "the object's keys are \"hands\"", KeypointFormat::kMediapipe);
  // Hands' labels without their landmarks.
  refused("{\"image\":{},\"multiHandedness\":[{\"index\":0,\"score\":0.97,\"label\":\"Left\"}]}",
          "multiHandedness: 1 entries but no multiHandLandmarks");
  refused("{\"handedness\":[[{\"score\":0.9,\"index\":0,\"categoryName\":\"Left\",\"displayName\":\"Left\"}]]}",
          "handedness: 1 entries but no landmarks");
}

}  // namespace
}  // namespace handrig
