#include <catch2/catch.hpp>

#include <chrono>
#include <fstream>
#include <thread>

#include "core/error.h"
#include "core/npy.h"
#include "tests/test_util.h"

using namespace handrig;

TEST_CASE("npy headers are 64-byte aligned and round trip", "[npy]") {
  const auto a = NpyArray::Float32({2, 3}, {1, 2, 3, 4, 5, 6});
  const std::string bytes = EncodeNpy(a);
  CHECK(bytes.substr(0, 6) == "\x93NUMPY");
  const size_t header_len = static_cast<unsigned char>(bytes[8]) | (static_cast<unsigned char>(bytes[9]) << 8);
  CHECK((10 + header_len) % 64 == 0);
  const auto b = DecodeNpy(bytes, "test");
  CHECK(b.descr == "<f4");
  CHECK(b.shape == std::vector<size_t>{2, 3});
  CHECK(b.ToDoubles() == std::vector<double>{1, 2, 3, 4, 5, 6});
  const auto one = DecodeNpy(EncodeNpy(NpyArray::Int64({3}, {7, 8, 9})), "1d");
  CHECK(one.shape == std::vector<size_t>{3});
  CHECK(one.ToDoubles() == std::vector<double>{7, 8, 9});
}

TEST_CASE("truncated and non-npy data give clear errors", "[npy]") {
  const std::string bytes = EncodeNpy(NpyArray::Float64({4}, {1, 2, 3, 4}));
  CHECK_THROWS_WITH(DecodeNpy(bytes.substr(0, bytes.size() - 3), "x.npy"), Catch::Contains("x.npy") && Catch::Contains("truncated"));
  CHECK_THROWS_WITH(DecodeNpy("hello world", "y.npy"), Catch::Contains("y.npy"));
}

TEST_CASE("npz archives round trip and load in numpy", "[npy]") {
  test::TempDir dir;
  const auto path = dir / "a.npz";
  WriteNpz(path, {{"x", NpyArray::Float32({2, 2}, {1, 2, 3, 4})}, {"n", NpyArray::Int64({1}, {42})}});
  const auto back = ReadNpz(path);
  REQUIRE(back.size() == 2);
  CHECK(back.at("x").ToDoubles() == std::vector<double>{1, 2, 3, 4});
  CHECK(back.at("n").ToDoubles() == std::vector<double>{42});
  std::string out;
  const int rc = test::Run("/usr/bin/python3 -c \"import numpy as np; d=np.load('" + path.string() +
                               "'); print(d['x'].sum(), d['x'].dtype, d['n'][0])\"", &out);
  INFO(out);
  CHECK(rc == 0);
  CHECK(out.find("10.0 float32 42") != std::string::npos);
}

TEST_CASE("the same arrays written twice give the same bytes", "[npy]") {
  test::TempDir dir;
  const std::map<std::string, NpyArray> arrays = {{"x", NpyArray::Float32({2, 2}, {1, 2, 3, 4})},
                                                  {"n", NpyArray::Int64({1}, {42})}};
  WriteNpz(dir / "a.npz", arrays);
  // Member times are DOS times with a 2-second step: wait long enough to see a clock-stamped one differ.
  std::this_thread::sleep_for(std::chrono::milliseconds(2100));
  WriteNpz(dir / "b.npz", arrays);
  auto slurp = [](const std::filesystem::path& p) {
    std::ifstream in(p, std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(in), {});
  };
  const std::string a = slurp(dir / "a.npz");
  CHECK(!a.empty());
  CHECK(a == slurp(dir / "b.npz"));
}

TEST_CASE("an npz written by numpy reads back", "[npy]") {
  test::TempDir dir;
  const auto path = dir / "np.npz";
  const int rc = test::Run("/usr/bin/python3 -c \"import numpy as np; np.savez_compressed('" + path.string() +
                           "', a=np.arange(6, dtype='<f8').reshape(2,3), b=np.array([1,2], dtype='<i4'))\"");
  REQUIRE(rc == 0);
  const auto d = ReadNpz(path);
  CHECK(d.at("a").shape == std::vector<size_t>{2, 3});
  CHECK(d.at("a").ToDoubles() == std::vector<double>{0, 1, 2, 3, 4, 5});
  CHECK(d.at("b").ToDoubles() == std::vector<double>{1, 2});
  CHECK_THROWS_AS(ReadNpz(dir / "missing.npz"), InputError);
}
