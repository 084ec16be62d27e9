// Tests of the dataset shard (vdt/sim/shards.hpp, docs/sim_shards.md): the writer -> reader round
// trip of every tensor, the F16 conversion against Eigen::half, no allocation, and bad input named.
#include <Eigen/Core>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <string>
#include <string_view>
#include <vector>

#include <doctest/doctest.h>
#include "alloc_counter.hpp"
#include "vdt/io/file.hpp"
#include "vdt/sim/shards.hpp"

namespace {

using namespace vdt;
using sim::ShardTensor;

std::uint16_t eigen_half_bits(float f) {
  const Eigen::half h(f);
  std::uint16_t b = 0;
  std::memcpy(&b, &h, sizeof b);
  return b;
}

float bits_float(std::uint32_t u) {
  float f = 0;
  std::memcpy(&f, &u, sizeof f);
  return f;
}

// A small shard: 2 BEV channels on a 3 x 4 grid, a 4 x 4 occupancy raster, 64 text bytes.
sim::ShardDims small_dims(io::DType bev = io::DType::f32, std::size_t channels = 2) {
  sim::ShardDims d;
  d.samples = 4;
  d.channels = channels, d.x = 3, d.y = 4;
  d.bev_dtype = bev;
  d.text = 64;
  d.occupancy = 4;
  return d;
}

// Sample k: every field a distinct function of k (BEV values are multiples of 1/8, exact in F16).
struct Made {
  sim::ShardSample s;
  std::vector<float> bev;
  std::vector<std::uint8_t> occ;
  std::string text;
  vlm::Response<float> answer;
};

void make_sample(Made& m, int k, const sim::ShardDims& d, bool ok) {
  m.bev.resize(d.bev_cells());
  for (std::size_t j = 0; j < m.bev.size(); ++j) m.bev[j] = static_cast<float>((static_cast<int>(j) + 3 * k) % 17) / 8.0f;
  m.occ.resize(d.occupancy_cells());
  for (std::size_t j = 0; j < m.occ.size(); ++j) m.occ[j] = static_cast<std::uint8_t>((j + static_cast<std::size_t>(k)) % 3 == 0);
  m.text = "answer " + std::string(static_cast<std::size_t>(5 + 7 * k), static_cast<char>('a' + k));
  sim::ShardSample& s = m.s;
  s = sim::ShardSample{};
  s.seed = 1000 + static_cast<std::uint64_t>(k);
  s.scenario = k % 9;
  s.bev = {m.bev.data(), m.bev.size()};
  for (std::size_t t = 0; t < 6; ++t) {
    s.gt_path[2 * t] = 2.0f * static_cast<float>(t + 1) + static_cast<float>(k);
    s.gt_path[2 * t + 1] = 0.25f * static_cast<float>(t);
    s.gt_valid[t] = t < 5 || k == 0;
  }
  for (std::size_t j = 0; j < s.past_path.size(); ++j) s.past_path[j] = -static_cast<float>(j) - 0.5f * static_cast<float>(k);
  for (std::size_t j = 0; j < s.past_valid.size(); ++j) s.past_valid[j] = j + static_cast<std::size_t>(k) >= 1;
  s.ego_status = {5.0f + static_cast<float>(k), -0.5f, 0.125f};
  m.answer = vlm::Response<float>{};
  m.answer.num_waypoints = 6;
  for (std::size_t t = 0; t < 6; ++t) m.answer.path[t] = {s.gt_path[2 * t] + 0.5f, s.gt_path[2 * t + 1] - 0.25f};
  m.answer.num_detections = static_cast<std::size_t>(k + 1);
  for (std::size_t i = 0; i < m.answer.num_detections; ++i) {
    vlm::Detection<float>& det = m.answer.detections[i];
    det.cls = static_cast<vlm::ObjectClass>((i + static_cast<std::size_t>(k)) % 10);
    det.x = 10.0f + static_cast<float>(i), det.y = -1.0f * static_cast<float>(i);
    det.has_distance = i % 2 == 0, det.distance = 11.0f;
    det.has_heading = i % 3 == 0, det.heading = 0.5f;
    det.size_dims = static_cast<std::uint8_t>(i % 2 == 0 ? 3 : 2);
    det.size[0] = 4.5f, det.size[1] = 1.8f, det.size[2] = 1.5f;
  }
  m.answer.advice.speed = vlm::Speed::decelerate;
  m.answer.advice.direction = vlm::Direction::left;
  s.answer_text = d.answers ? std::string_view(m.text) : std::string_view();
  s.answer_ok = ok && d.answers;
  s.answer = &m.answer;
  for (std::size_t a = 0; a < sim::kMaxAgents; ++a) s.gt_box_class[a] = a < 3 ? static_cast<std::uint8_t>(a) : 255;
  for (std::size_t j = 0; j < s.gt_boxes.size(); ++j) s.gt_boxes[j] = static_cast<float>(j % 11) - static_cast<float>(k);
  for (std::size_t j = 0; j < s.gt_box_valid.size(); ++j) s.gt_box_valid[j] = (j % sim::kMaxAgents) < 3;
  s.occupancy = {m.occ.data(), m.occ.size()};
}

template <class T>
std::vector<T> read_all(const io::TensorInfo* t) {
  REQUIRE(t != nullptr);
  std::vector<T> v(static_cast<std::size_t>(t->numel()));
  REQUIRE(t->copy_to(v.data(), v.size()).is_ok());
  return v;
}

bool same_or_both_nan(float a, float b) { return (std::isnan(a) && std::isnan(b)) || a == b; }

// Writes samples [0, n) (sample `broken` with answer_ok = 0) and returns the file bytes.
std::vector<unsigned char> write_shard(const sim::ShardDims& d, std::vector<Made>& made, int n, int broken) {
  std::vector<unsigned char> storage(sim::ShardWriter::storage_bytes(d));
  sim::ShardWriter w;
  REQUIRE(w.reset(d, {storage.data(), storage.size()}).is_ok());
  made.resize(static_cast<std::size_t>(n));
  for (int k = 0; k < n; ++k) {
    make_sample(made[static_cast<std::size_t>(k)], k, d, k != broken);
    REQUIRE(w.add(made[static_cast<std::size_t>(k)].s).is_ok());
  }
  const sim::ShardMeta meta{"a,b", "x -1 1 0.5", "test"};
  const std::uint64_t size = w.file_size(meta);
  std::vector<unsigned char> file;
  REQUIRE(w.write([&](const void* p, std::size_t len) {
              file.insert(file.end(), static_cast<const unsigned char*>(p), static_cast<const unsigned char*>(p) + len);
              return true;
            }, meta).is_ok());
  CHECK(file.size() == size);
  CHECK(w.size() == 0);
  return file;
}

void check_round_trip(const sim::ShardDims& d) {
  std::vector<Made> made;
  const int n = 3, broken = 1;
  const std::vector<unsigned char> file = write_shard(d, made, n, broken);
  io::SafetensorsArchive<32> ar;
  REQUIRE(ar.open(file.data(), file.size()).is_ok());
  sim::ShardView v;
  const Status st = sim::read_shard(ar.file(), v);
  REQUIRE_MESSAGE(st.is_ok(), st.message());
  CHECK(v.dims.samples == 3);
  CHECK(v.dims.channels == d.channels);
  CHECK(v.has_bev() == d.has_bev());
  CHECK(v.has_answers() == d.answers);
  CHECK(v.dims.answers == d.answers);
  CHECK(v.dims.agents == sim::kMaxAgents);
  CHECK(v.dims.occupancy == 4);
  std::size_t longest = 0;
  for (const Made& m : made) longest = m.text.size() > longest ? m.text.size() : longest;
  CHECK(v.dims.text == (d.answers ? longest : 0));  // L = the longest answer of the shard
  const Status values = sim::check_shard_values(v);
  CHECK_MESSAGE(values.is_ok(), values.message());
  char value[32];
  REQUIRE(ar.file().metadata_value("format", value, sizeof value));
  CHECK(std::string_view(value) == "vdt-sim-shard-1");
  REQUIRE(ar.file().metadata_value("channels", value, sizeof value));
  CHECK(std::string_view(value) == "a,b");

  const auto seed = read_all<std::int64_t>(v[ShardTensor::seed]);
  const auto scenario = read_all<std::int32_t>(v[ShardTensor::scenario]);
  const auto gt_path = read_all<float>(v[ShardTensor::gt_path]);
  const auto gt_valid = read_all<std::uint8_t>(v[ShardTensor::gt_valid]);
  const auto past = read_all<float>(v[ShardTensor::past_path]);
  const auto past_valid = read_all<std::uint8_t>(v[ShardTensor::past_valid]);
  const auto ego = read_all<float>(v[ShardTensor::ego_status]);
  const auto boxes = read_all<float>(v[ShardTensor::gt_boxes]);
  const auto box_class = read_all<std::uint8_t>(v[ShardTensor::gt_box_class]);
  const auto box_valid = read_all<std::uint8_t>(v[ShardTensor::gt_box_valid]);
  const auto occ = read_all<std::uint8_t>(v[ShardTensor::occupancy]);
  std::vector<float> bev;
  if (v.has_bev()) bev = read_all<float>(v[ShardTensor::bev]);  // F16 -> float is exact
  const std::size_t D = sim::kShardDetections, A = sim::kMaxAgents, L = v.dims.text;
  for (std::size_t k = 0; k < static_cast<std::size_t>(n); ++k) {
    CAPTURE(k);
    const sim::ShardSample& s = made[k].s;
    CHECK(seed[k] == static_cast<std::int64_t>(s.seed));
    CHECK(scenario[k] == s.scenario);
    for (std::size_t j = 0; j < made[k].bev.size() && d.has_bev(); ++j) CHECK(bev[k * made[k].bev.size() + j] == made[k].bev[j]);
    for (std::size_t j = 0; j < 12; ++j) CHECK(gt_path[k * 12 + j] == s.gt_path[j]);
    for (std::size_t j = 0; j < 6; ++j) CHECK(gt_valid[k * 6 + j] == s.gt_valid[j]);
    for (std::size_t j = 0; j < 12; ++j) CHECK(past[k * 12 + j] == s.past_path[j]);
    for (std::size_t j = 0; j < 4; ++j) CHECK(past_valid[k * 4 + j] == s.past_valid[j]);
    for (std::size_t j = 0; j < 3; ++j) CHECK(ego[k * 3 + j] == s.ego_status[j]);
    for (std::size_t j = 0; j < s.gt_boxes.size(); ++j) CHECK(boxes[k * s.gt_boxes.size() + j] == s.gt_boxes[j]);
    for (std::size_t a = 0; a < A; ++a) CHECK(box_class[k * A + a] == s.gt_box_class[a]);
    for (std::size_t j = 0; j < s.gt_box_valid.size(); ++j) CHECK(box_valid[k * s.gt_box_valid.size() + j] == s.gt_box_valid[j]);
    for (std::size_t j = 0; j < made[k].occ.size(); ++j) CHECK(occ[k * made[k].occ.size() + j] == made[k].occ[j]);
  }
  if (!d.answers) {
    for (ShardTensor t : {ShardTensor::proposal, ShardTensor::answer_text, ShardTensor::det_size, ShardTensor::advice_speed}) {
      CHECK(v[t] == nullptr);
    }
    return;
  }
  const auto proposal = read_all<float>(v[ShardTensor::proposal]);
  const auto ok = read_all<std::uint8_t>(v[ShardTensor::answer_ok]);
  const auto text = read_all<std::uint8_t>(v[ShardTensor::answer_text]);
  const auto len = read_all<std::int32_t>(v[ShardTensor::answer_len]);
  const auto det_count = read_all<std::int32_t>(v[ShardTensor::det_count]);
  const auto det_class = read_all<std::int32_t>(v[ShardTensor::det_class]);
  const auto det_xy = read_all<float>(v[ShardTensor::det_xy]);
  const auto det_distance = read_all<float>(v[ShardTensor::det_distance]);
  const auto det_heading = read_all<float>(v[ShardTensor::det_heading]);
  const auto det_size = read_all<float>(v[ShardTensor::det_size]);
  const auto speed = read_all<std::int32_t>(v[ShardTensor::advice_speed]);
  const auto direction = read_all<std::int32_t>(v[ShardTensor::advice_direction]);
  for (std::size_t k = 0; k < static_cast<std::size_t>(n); ++k) {
    CAPTURE(k);
    const bool good = static_cast<int>(k) != broken;
    CHECK(ok[k] == (good ? 1 : 0));
    CHECK(len[k] == static_cast<std::int32_t>(made[k].text.size()));
    CHECK(std::string(text.begin() + static_cast<std::ptrdiff_t>(k * L),
                      text.begin() + static_cast<std::ptrdiff_t>(k * L + made[k].text.size())) == made[k].text);
    for (std::size_t j = made[k].text.size(); j < L; ++j) CHECK(text[k * L + j] == 0);  // zero padded
    const vlm::Response<float>& r = made[k].answer;
    for (std::size_t t = 0; t < 6; ++t) {
      if (good) {
        CHECK(proposal[k * 12 + 2 * t] == r.path[t].x);
        CHECK(proposal[k * 12 + 2 * t + 1] == r.path[t].y);
      } else {
        CHECK(std::isnan(proposal[k * 12 + 2 * t]));  // a broken answer has no proposal
        CHECK(std::isnan(proposal[k * 12 + 2 * t + 1]));
      }
    }
    const std::size_t nd = good ? r.num_detections : 0;
    CHECK(det_count[k] == static_cast<std::int32_t>(nd));
    for (std::size_t i = 0; i < D; ++i) {
      CAPTURE(i);
      const std::size_t at = k * D + i;
      if (i < nd) {
        const vlm::Detection<float>& det = r.detections[i];
        CHECK(det_class[at] == static_cast<std::int32_t>(det.cls));
        CHECK(det_xy[2 * at] == det.x);
        CHECK(det_xy[2 * at + 1] == det.y);
        CHECK(same_or_both_nan(det_distance[at], det.has_distance ? det.distance : NAN));
        CHECK(same_or_both_nan(det_heading[at], det.has_heading ? det.heading : NAN));
        for (std::size_t c = 0; c < 3; ++c) CHECK(same_or_both_nan(det_size[3 * at + c], c < det.size_dims ? det.size[c] : NAN));
      } else {
        CHECK(det_class[at] == -1);
        CHECK(std::isnan(det_xy[2 * at]));
        CHECK(std::isnan(det_distance[at]));
        CHECK(std::isnan(det_heading[at]));
        CHECK(std::isnan(det_size[3 * at + 2]));
      }
    }
    CHECK(speed[k] == (good ? static_cast<std::int32_t>(vlm::Speed::decelerate) : -1));
    CHECK(direction[k] == (good ? static_cast<std::int32_t>(vlm::Direction::left) : -1));
  }
}

}  // namespace

TEST_CASE("sim shards: float_to_f16 rounds as Eigen::half") {
  // Every binary16 value survives float and back.
  for (std::uint32_t h = 0; h < 0x10000U; ++h) {
    const auto bits = static_cast<std::uint16_t>(h);
    const float f = io::f16_to_float(bits);
    if (std::isnan(f)) {
      CHECK((sim::detail::float_to_f16(f) & 0x7C00U) == 0x7C00U);
      CHECK((sim::detail::float_to_f16(f) & 0x3FFU) != 0);
      continue;
    }
    CHECK(sim::detail::float_to_f16(f) == bits);
  }
  // A sweep of float bit patterns (every 4099th: all exponents, the ties and the subnormal and
  // overflow edges among them) against Eigen's round-to-nearest-even, bit for bit (NaN: class only).
  std::size_t differ = 0;
  for (std::uint64_t u = 0; u <= 0xFFFFFFFFULL; u += 4099) {
    const float f = bits_float(static_cast<std::uint32_t>(u));
    const std::uint16_t mine = sim::detail::float_to_f16(f), eigen = eigen_half_bits(f);
    if (std::isnan(f) ? (mine & 0x7C00U) != 0x7C00U || (mine & 0x3FFU) == 0 : mine != eigen) ++differ;
  }
  CHECK(differ == 0);
  // Exact ties: the midpoint of two neighbouring halves goes to the even one.
  for (std::uint32_t h = 1; h < 0x7BFFU; h += 37) {
    const float lo = io::f16_to_float(static_cast<std::uint16_t>(h));
    const float hi = io::f16_to_float(static_cast<std::uint16_t>(h + 1));
    const float mid = lo + (hi - lo) / 2;  // exact in float: the halves have 13 fewer mantissa bits
    CHECK(sim::detail::float_to_f16(mid) == ((h & 1U) == 0 ? h : h + 1));
    CHECK(sim::detail::float_to_f16(mid) == eigen_half_bits(mid));
  }
  CHECK(sim::detail::float_to_f16(65504.0f) == 0x7BFFU);
  CHECK(sim::detail::float_to_f16(65520.0f) == 0x7C00U);   // the tie above the largest half: infinity
  CHECK(sim::detail::float_to_f16(-1e9f) == 0xFC00U);
  CHECK(sim::detail::float_to_f16(bits_float(0x33000000U)) == 0);       // 2^-25, a tie with 0: even
  CHECK(sim::detail::float_to_f16(bits_float(0x33000001U)) == 1);       // just above: the smallest subnormal
}

TEST_CASE("sim shards: writer -> reader round trip of every tensor") {
  SUBCASE("F32 BEV") { check_round_trip(small_dims(io::DType::f32)); }
  SUBCASE("F16 BEV") { check_round_trip(small_dims(io::DType::f16)); }
  SUBCASE("no BEV") { check_round_trip(small_dims(io::DType::f16, 0)); }
  SUBCASE("ground truth only (the nuScenes converter's shards)") {
    sim::ShardDims d = small_dims(io::DType::f16, 0);
    d.answers = false;
    check_round_trip(d);
  }
}

TEST_CASE("sim shards: the same samples give the same bytes, and no allocation") {
  const sim::ShardDims d = small_dims(io::DType::f16);
  std::vector<Made> a, b;
  CHECK(write_shard(d, a, 3, 2) == write_shard(d, b, 3, 2));
  std::vector<Made> made(4);
  for (int k = 0; k < 4; ++k) make_sample(made[static_cast<std::size_t>(k)], k, d, true);
  std::vector<unsigned char> storage(sim::ShardWriter::storage_bytes(d)), out(1 << 16);
  sim::ShardWriter w;
  std::size_t at = 0;
  const auto counts = testing::count_allocations([&] {
    REQUIRE(w.reset(d, {storage.data(), storage.size()}).is_ok());
    for (const Made& m : made) REQUIRE(w.add(m.s).is_ok());
    CHECK(w.full());
    REQUIRE(w.write([&](const void* p, std::size_t len) {
                if (len > out.size() - at) return false;
                std::memcpy(out.data() + at, p, len);
                at += len;
                return true;
              }, sim::ShardMeta{}).is_ok());
  });
  CHECK(counts.total() == 0);
  CHECK(at > 0);
}

TEST_CASE("sim shards: fill_ground_truth copies a Frame") {
  static sim::Frame f;
  f = sim::Frame{};
  f.seed = 77;
  f.scenario = sim::Scenario::turn_left;
  f.speed = 4.5, f.accel = -1.25, f.yaw_rate = 0.0625;
  for (std::size_t t = 0; t < 6; ++t) {
    f.future[t] = {1.5 * static_cast<double>(t + 1), 0.25 * static_cast<double>(t), 0.0};
    f.future_valid[t] = t < 4;
  }
  for (std::size_t t = 0; t < 4; ++t) f.past[t] = {-2.0 + 0.5 * static_cast<double>(t), 0.125, -0.0625};
  f.n_agents = 3;
  const vlm::ObjectClass classes[3] = {vlm::ObjectClass::bus, vlm::ObjectClass::pedestrian, vlm::ObjectClass::traffic_cone};
  for (std::size_t a = 0; a < 3; ++a) {
    f.agents[a].cls = classes[a];
    for (std::size_t t = 0; t < 6; ++t) {
      sim::Agent& g = f.agents_future[t][a];
      g.cls = classes[a];
      g.x = 10.0 * static_cast<double>(a) + static_cast<double>(t), g.y = -2.0, g.yaw = 0.5;
      g.length = 4.0 + static_cast<double>(a), g.width = 2.0;
    }
  }
  static sim::ShardSample s;
  sim::fill_ground_truth(f, s);
  CHECK(s.seed == 77);
  CHECK(s.scenario == static_cast<std::int32_t>(sim::Scenario::turn_left));
  CHECK(s.gt_path[4] == 4.5f);
  CHECK(s.gt_path[5] == 0.5f);
  CHECK(s.gt_valid[3] == 1);
  CHECK(s.gt_valid[4] == 0);
  CHECK(s.past_path[3] == -1.5f);
  CHECK(s.past_path[5] == -0.0625f);
  CHECK(s.ego_status[0] == 4.5f);
  CHECK(s.ego_status[1] == -1.25f);
  CHECK(s.ego_status[2] == 0.0625f);
  CHECK(s.gt_box_class[0] == static_cast<std::uint8_t>(eval::BoxClass::vehicle));
  CHECK(s.gt_box_class[1] == static_cast<std::uint8_t>(eval::BoxClass::pedestrian));
  CHECK(s.gt_box_class[2] == static_cast<std::uint8_t>(eval::BoxClass::other));
  CHECK(s.gt_box_class[3] == 255);
  const float* b = &s.gt_boxes[(2 * sim::kMaxAgents + 1) * 5];  // step 2, agent 1
  CHECK(b[0] == 12.0f);
  CHECK(b[1] == -2.0f);
  CHECK(b[2] == 0.5f);
  CHECK(b[3] == 5.0f);
  CHECK(b[4] == 2.0f);
  CHECK(s.gt_box_valid[2 * sim::kMaxAgents + 1] == 1);
  CHECK(s.gt_box_valid[5 * sim::kMaxAgents + 1] == 0);  // past the episode's ground truth
  CHECK(s.gt_box_valid[2 * sim::kMaxAgents + 3] == 0);  // no agent 3
}

TEST_CASE("sim shards: the writer refuses bad samples, naming the field") {
  const sim::ShardDims d = small_dims();
  std::vector<unsigned char> storage(sim::ShardWriter::storage_bytes(d));
  sim::ShardWriter w;
  auto contains = [](const Status& s, const char* what) {
    return !s.is_ok() && std::string_view(s.message()).find(what) != std::string_view::npos;
  };
  CHECK(contains(w.add(sim::ShardSample{}), "before reset"));
  CHECK(contains(w.reset(d, {storage.data(), storage.size() - 1}), "needs"));
  sim::ShardDims huge = d;
  huge.samples = std::numeric_limits<std::size_t>::max() / 2;
  CHECK(sim::ShardWriter::storage_bytes(huge) == std::numeric_limits<std::size_t>::max());  // saturated, not wrapped
  CHECK(contains(w.reset(huge, {storage.data(), storage.size()}), "overflows"));
  sim::ShardDims zero = d;
  zero.samples = 0;
  CHECK(contains(w.reset(zero, {storage.data(), storage.size()}), "0 samples"));
  sim::ShardDims bad_dtype = d;
  bad_dtype.bev_dtype = io::DType::i32;
  CHECK(contains(w.reset(bad_dtype, {storage.data(), storage.size()}), "F16 or F32"));
  REQUIRE(w.reset(d, {storage.data(), storage.size()}).is_ok());
  CHECK(contains(w.write([](const void*, std::size_t) { return true; }, {}), "no samples"));
  Made m;
  make_sample(m, 0, d, true);
  sim::ShardSample s = m.s;
  s.bev = {m.bev.data(), m.bev.size() - 1};
  CHECK(contains(w.add(s), "bev has 23 values, expected 24"));
  s = m.s;
  s.occupancy = {m.occ.data(), 5};
  CHECK(contains(w.add(s), "occupancy has 5 cells"));
  s = m.s;
  const std::string long_text(65, 'x');
  s.answer_text = long_text;
  CHECK(contains(w.add(s), "answer_text has 65 bytes"));
  s = m.s;
  s.answer = nullptr;
  CHECK(contains(w.add(s), "answer_ok without an answer"));
  s = m.s;
  m.answer.num_waypoints = 5;
  CHECK(contains(w.add(s), "proposal has 5 waypoints, expected 6"));
  m.answer.num_waypoints = 6;
  s.gt_box_class[4] = 7;
  CHECK(contains(w.add(s), "gt_box_class[4] is 7"));
  s = m.s;
  s.seed = std::uint64_t{1} << 63;  // one past INT64_MAX: would be stored as a negative I64
  CHECK(contains(w.add(s), "shard sample 9223372036854775808: seed above 2^63-1"));
  s.seed = (std::uint64_t{1} << 63) - 1;  // the largest seed the I64 holds is accepted
  REQUIRE(w.add(s).is_ok());
  REQUIRE(w.reset(d, {storage.data(), storage.size()}).is_ok());
  CHECK(w.size() == 0);  // nothing refused was stored
  for (int k = 0; k < 4; ++k) REQUIRE(w.add(m.s).is_ok());
  CHECK(contains(w.add(m.s), "holds 4 samples already"));
  CHECK(contains(w.write([](const void*, std::size_t) { return false; }, {}), "sink refused"));
}

TEST_CASE("sim shards: read_shard names the tensor that is wrong") {
  const sim::ShardDims d = small_dims();
  std::vector<Made> made;
  const std::vector<unsigned char> bytes = write_shard(d, made, 2, -1);
  io::SafetensorsArchive<32> ar;
  REQUIRE(ar.open(bytes.data(), bytes.size()).is_ok());
  const io::SafetensorsFile& good = ar.file();
  // A copy of the tensor table to break one entry at a time.
  std::vector<io::TensorInfo> table(good.archive.begin(), good.archive.end());
  auto find = [&](std::string_view name) -> io::TensorInfo& {
    for (io::TensorInfo& t : table)
      if (t.name == name) return t;
    FAIL("no tensor ", name);
    return table[0];
  };
  auto read = [&](std::string_view metadata = R"({"format":"vdt-sim-shard-1"})") {
    io::SafetensorsFile f;
    f.archive = io::Archive{table.data(), table.size()};
    f.metadata = metadata;
    sim::ShardView v;
    return std::string(sim::read_shard(f, v).message());
  };
  CHECK(read() == "");
  CHECK(read("").find("no __metadata__ \"format\"") != std::string::npos);
  CHECK(read(R"({"format":"vdt-sim-shard-2"})").find("format 'vdt-sim-shard-2'") != std::string::npos);

  const std::vector<io::TensorInfo> pristine = table;
  find("gt_path").shape[2] = 3;
  CHECK(read().find("tensor 'gt_path' has extent 3 at dimension 2, expected 2") != std::string::npos);
  table = pristine;
  find("det_class").dtype = io::DType::i64;
  CHECK(read().find("tensor 'det_class' has dtype I64, expected I32") != std::string::npos);
  table = pristine;
  find("bev").dtype = io::DType::f64;
  CHECK(read().find("tensor 'bev' has dtype F64, expected F16 or F32") != std::string::npos);
  table = pristine;
  find("occupancy").rank = 3;
  CHECK(read().find("tensor 'occupancy' has rank 3, expected 4") != std::string::npos);
  table = pristine;
  find("answer_ok").shape[0] = 3;  // N differs from seed's
  CHECK(read().find("tensor 'answer_ok' has N = 3 at dimension 0, other tensors 2") != std::string::npos);
  table = pristine;
  find("gt_box_valid").shape[2] = 31;  // A differs from gt_boxes'
  CHECK(read().find("tensor 'gt_box_valid' has A = 31") != std::string::npos);
  table = pristine;
  find("proposal").name = "proposals";
  CHECK(read().find("unexpected tensor 'proposals'") != std::string::npos);
  table = pristine;
  table.erase(table.begin() + (&find("advice_speed") - table.data()));
  CHECK(read().find("tensor 'advice_speed' is missing") != std::string::npos);
  table = pristine;
  table.erase(table.begin() + (&find("bev") - table.data()));
  CHECK(read() == "");  // bev is optional
  table = pristine;
  table.erase(table.begin() + (&find("proposal") - table.data()));
  CHECK(read().find("tensor 'answer_ok' without 'proposal'") != std::string::npos);
  table = pristine;
  for (std::string_view name : {"proposal", "answer_ok", "answer_text", "answer_len", "det_count", "det_class", "det_xy",
                                "det_distance", "det_heading", "det_size", "advice_speed", "advice_direction"}) {
    table.erase(table.begin() + (&find(name) - table.data()));
  }
  CHECK(read() == "");  // a ground-truth-only shard
  table.erase(table.begin() + (&find("past_valid") - table.data()));
  CHECK(read().find("tensor 'past_valid' is missing") != std::string::npos);
}

// The files of two other writers: vdt_synth (this writer, through the program) and
// tools/nuscenes_to_shards.py (numpy, tools/vdt_io.py's safetensors writer), made by the ctest
// fixtures sim.synth and sim.nuscenes_shard_file (tests/CMakeLists.txt, block sim (dataset)).
TEST_CASE("sim shards: read_shard reads what vdt_synth and nuscenes_to_shards.py wrote") {
  struct Want {
    const char* file;
    std::size_t samples;
    bool bev, answers;
  };
  const Want wants[] = {{"/sim_synth/a/shard_00000.safetensors", 4, true, true},
                        {"/sim_nuscenes/shard_00000.safetensors", 9, false, false}};
  for (const Want& w : wants) {
    const std::string path = std::string(VDT_GENERATED_DIR) + w.file;
    CAPTURE(path);
    auto file = io::FileBuffer::read(path.c_str());
    REQUIRE_MESSAGE(file.has_value(), "run through ctest: the sim.synth and sim.nuscenes_shard_file fixtures write " << path);
    io::SafetensorsArchive<32> ar;
    REQUIRE(ar.open(file->data(), file->size()).is_ok());
    sim::ShardView v;
    const Status st = sim::read_shard(ar.file(), v);
    REQUIRE_MESSAGE(st.is_ok(), st.message());
    CHECK(v.dims.samples == w.samples);
    CHECK(v.has_bev() == w.bev);
    CHECK(v.has_answers() == w.answers);
    CHECK(v.dims.agents == sim::kMaxAgents);
    CHECK(v.dims.occupancy == 200);
    const Status values = sim::check_shard_values(v);
    CHECK_MESSAGE(values.is_ok(), values.message());
    const auto seed = read_all<std::int64_t>(v[ShardTensor::seed]);
    for (std::size_t i = 0; i < w.samples; ++i) CHECK(seed[i] == static_cast<std::int64_t>(i));  // both start at 0
    const auto occ = read_all<std::uint8_t>(v[ShardTensor::occupancy]);
    std::size_t ones = 0, other = 0;
    for (std::uint8_t c : occ) (c == 1 ? ones : other) += c;
    CHECK(other == 0);  // cells are 0 or 1
    CHECK(ones > 0);    // some agent occupies some cell
    if (w.bev) {
      CHECK(v.dims.channels == 8);  // sim::kBevChannels (sensors.hpp, not included: compile time)
      CHECK(v.dims.x == 50);  // --grid coarse: 100 m at 2 m
      CHECK(v.dims.bev_dtype == io::DType::f16);
    }
    if (w.answers) {
      const auto ok = read_all<std::uint8_t>(v[ShardTensor::answer_ok]);
      const auto proposal = read_all<float>(v[ShardTensor::proposal]);
      for (std::size_t i = 0; i < w.samples; ++i) {
        for (std::size_t j = 0; j < 12; ++j) CHECK(std::isfinite(proposal[i * 12 + j]) == (ok[i] == 1));
      }
    } else {
      const auto scenario = read_all<std::int32_t>(v[ShardTensor::scenario]);
      for (std::int32_t s : scenario) CHECK(s == -1);  // nuScenes has no scenario
    }
  }
}

TEST_CASE("sim shards: check_shard_values names the sample and the value") {
  const sim::ShardDims d = small_dims();
  std::vector<Made> made;
  const std::vector<unsigned char> pristine = write_shard(d, made, 3, 1);  // sample 1 broken
  std::vector<unsigned char> bytes;
  io::SafetensorsArchive<32> ar;
  sim::ShardView v;
  // Reopens a fresh copy, lets `edit` change one tensor's bytes in it, and checks the values.
  auto check = [&](std::string_view name, std::size_t byte, std::vector<unsigned char> value) {
    bytes = pristine;
    REQUIRE(ar.open(bytes.data(), bytes.size()).is_ok());
    REQUIRE(sim::read_shard(ar.file(), v).is_ok());
    const io::TensorInfo* t = ar.archive().find(name);
    REQUIRE(t != nullptr);
    REQUIRE(byte + value.size() <= t->nbytes);
    if (!value.empty()) std::memcpy(bytes.data() + (t->bytes() - bytes.data()) + byte, value.data(), value.size());
    return std::string(sim::check_shard_values(v).message());
  };
  CHECK(check("seed", 0, {}) == "");
  const std::size_t cells = 6 * 4 * 4;
  CHECK(check("occupancy", cells + 5, {2}) == "shard: tensor 'occupancy' sample 1 holds 2, expected 0 .. 1");
  CHECK(check("gt_box_class", 3, {7}) == "shard: tensor 'gt_box_class' sample 0 holds 7, expected 0 .. 2 or 255");
  CHECK(check("gt_valid", 6 * 2, {1, 3}).find("'gt_valid' sample 2 holds 3") != std::string::npos);
  CHECK(check("answer_len", 4, {0xE8, 0x03, 0, 0}).find("'answer_len' sample 1 holds 1000") != std::string::npos);
  CHECK(check("det_count", 0, {33, 0, 0, 0}).find("'det_count' sample 0 holds 33, expected 0 .. 32") != std::string::npos);
  CHECK(check("det_class", 4 * 5, {3, 0, 0, 0}).find("det_class[5] is 3 with det_count 1") != std::string::npos);
  CHECK(check("advice_speed", 4, {2, 0, 0, 0}).find("sample 1 has answer_ok 0") != std::string::npos);
  CHECK(check("advice_direction", 8, {0xFF, 0xFF, 0xFF, 0xFF}).find("sample 2 has answer_ok 1") != std::string::npos);
}
