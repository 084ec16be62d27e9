// vdt/sim/shards.hpp - the dataset shard: N samples' tensors in one safetensors file
// (docs/sim_shards.md has the layout table; tools/sim_shards.py reads it in Python, and
// tools/nuscenes_to_shards.py writes the same files from nuScenes).
//
// ShardWriter gathers samples into caller storage (ShardWriter::storage_bytes(dims) bytes; every
// store is a memcpy, so the storage needs no alignment) and writes them as one safetensors file
// through io::write_safetensors. read_shard() binds a parsed file's tensors by name and checks
// every dtype and shape against the layout, naming the tensor that is wrong; check_shard_values()
// checks the integer contents (masks, classes, counts) of a shard read back. Nothing allocates
// or throws. One table (detail::kShardSpecs) drives both, so the writer and the reader cannot disagree.
//
// Frames and units: the ego frame of the sample's keyframe (x forward, y left, rear axle origin),
// metres, seconds, radians counter-clockwise from +x, as a sim::Frame.
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <limits>
#include <string_view>

#include "vdt/core/checks.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/eval/box.hpp"
#include "vdt/io/safetensors.hpp"
#include "vdt/io/tensor.hpp"
#include "vdt/sim/scene.hpp"
#include "vdt/vlm/response.hpp"

namespace vdt::sim {

inline constexpr std::string_view kShardFormat = "vdt-sim-shard-1";
inline constexpr std::size_t kShardDetections = 32;  // D: detections per sample, -1 class padding
inline constexpr std::size_t kShardBoxFields = 5;    // x, y, yaw, length, width
inline constexpr std::uint8_t kShardNoBoxClass = 255;

// The tensors of a shard, in the order of the layout table.
enum class ShardTensor : std::uint8_t {
  seed, scenario, bev, gt_path, gt_valid, past_path, past_valid, ego_status, proposal, answer_ok,
  answer_text, answer_len, det_count, det_class, det_xy, det_distance, det_heading, det_size,
  advice_speed, advice_direction, gt_boxes, gt_box_class, gt_box_valid, occupancy,
};
inline constexpr std::size_t kNumShardTensors = 24;

namespace detail {

// A shape extent: a literal (>= 0) or one of the shard's free dimensions (< 0).
enum ShardDim : std::int32_t { kDimN = -1, kDimC = -2, kDimX = -3, kDimY = -4, kDimL = -5, kDimA = -6, kDimG = -7 };

// Tensors come in groups: always present, the BEV grid (absent without camera features, as in
// the nuScenes converter's shards), the VLM answer (absent in a ground-truth-only set).
enum class ShardGroup : std::uint8_t { always, bev, answer };

struct ShardTensorSpec {
  std::string_view name;
  io::DType dtype;  // bev: F16 or F32 (ShardDims::bev_dtype); the table says F32
  std::size_t rank;
  std::int32_t dims[4];
  ShardGroup group = ShardGroup::always;
};

constexpr std::int32_t kT = kFutureSteps, kP = kPastSteps, kD = static_cast<std::int32_t>(kShardDetections);
inline constexpr ShardTensorSpec kShardSpecs[kNumShardTensors] = {
    {"seed", io::DType::i64, 1, {kDimN}},
    {"scenario", io::DType::i32, 1, {kDimN}},
    {"bev", io::DType::f32, 4, {kDimN, kDimC, kDimX, kDimY}, ShardGroup::bev},
    {"gt_path", io::DType::f32, 3, {kDimN, kT, 2}},
    {"gt_valid", io::DType::u8, 2, {kDimN, kT}},
    {"past_path", io::DType::f32, 3, {kDimN, kP, 3}},
    {"past_valid", io::DType::u8, 2, {kDimN, kP}},
    {"ego_status", io::DType::f32, 2, {kDimN, 3}},
    {"proposal", io::DType::f32, 3, {kDimN, kT, 2}, ShardGroup::answer},
    {"answer_ok", io::DType::u8, 1, {kDimN}, ShardGroup::answer},
    {"answer_text", io::DType::u8, 2, {kDimN, kDimL}, ShardGroup::answer},
    {"answer_len", io::DType::i32, 1, {kDimN}, ShardGroup::answer},
    {"det_count", io::DType::i32, 1, {kDimN}, ShardGroup::answer},
    {"det_class", io::DType::i32, 2, {kDimN, kD}, ShardGroup::answer},
    {"det_xy", io::DType::f32, 3, {kDimN, kD, 2}, ShardGroup::answer},
    {"det_distance", io::DType::f32, 2, {kDimN, kD}, ShardGroup::answer},
    {"det_heading", io::DType::f32, 2, {kDimN, kD}, ShardGroup::answer},
    {"det_size", io::DType::f32, 3, {kDimN, kD, 3}, ShardGroup::answer},
    {"advice_speed", io::DType::i32, 1, {kDimN}, ShardGroup::answer},
    {"advice_direction", io::DType::i32, 1, {kDimN}, ShardGroup::answer},
    {"gt_boxes", io::DType::f32, 4, {kDimN, kT, kDimA, static_cast<std::int32_t>(kShardBoxFields)}},
    {"gt_box_class", io::DType::u8, 2, {kDimN, kDimA}},
    {"gt_box_valid", io::DType::u8, 3, {kDimN, kT, kDimA}},
    {"occupancy", io::DType::u8, 4, {kDimN, kT, kDimG, kDimG}},
};

// IEEE binary16 bits of f, rounded to nearest even (as Eigen::half and numpy's astype(float16):
// overflow to infinity, NaN kept quiet with its sign, subnormals exact; tests/sim check it
// against Eigen::half).
inline std::uint16_t float_to_f16(float f) noexcept {
  std::uint32_t u = 0;
  std::memcpy(&u, &f, sizeof u);
  const auto sign = static_cast<std::uint16_t>((u >> 16) & 0x8000U);
  u &= 0x7FFFFFFFU;
  if (u > 0x7F800000U) return static_cast<std::uint16_t>(sign | 0x7E00U);  // NaN
  if (u >= 0x47800000U) return static_cast<std::uint16_t>(sign | 0x7C00U);  // >= 65536 (and inf): inf
  if (u < 0x38800000U) {                                                    // below 2^-14: subnormal or 0
    // f = m * 2^(e-150) with the implicit bit; the half subnormal unit is 2^-24.
    const std::uint32_t e = u >> 23;
    if (e < 102) return sign;  // below half the smallest subnormal (2^-25): 0
    const std::uint32_t m = (u & 0x7FFFFFU) | 0x800000U;
    const std::uint32_t shift = 126 - e;  // 14 .. 24
    std::uint32_t h = m >> shift;
    const std::uint32_t rest = m & ((1U << shift) - 1), half = 1U << (shift - 1);
    if (rest > half || (rest == half && (h & 1U) != 0)) ++h;
    return static_cast<std::uint16_t>(sign | h);
  }
  // Normal: rebias the exponent (127 -> 15) and round the 13 dropped mantissa bits; a carry
  // into the exponent is the right result (up to 0x7C00, infinity, at the top).
  std::uint32_t h = (u - 0x38000000U) >> 13;
  const std::uint32_t rest = u & 0x1FFFU;
  if (rest > 0x1000U || (rest == 0x1000U && (h & 1U) != 0)) ++h;
  return static_cast<std::uint16_t>(sign | h);
}

}  // namespace detail

constexpr std::string_view shard_tensor_name(ShardTensor t) noexcept {
  return detail::kShardSpecs[static_cast<std::size_t>(t)].name;
}

// The free dimensions of a shard. For a writer they are capacities (samples, text); for a shard
// read back, the extents found in the file.
struct ShardDims {
  std::size_t samples = 256;                  // N
  std::size_t channels = 0, x = 0, y = 0;     // the BEV grid (C, X, Y); channels 0: no "bev" tensor
  io::DType bev_dtype = io::DType::f16;       // F16 or F32
  std::size_t text = 4096;                    // L: answer bytes per sample (the writer's capacity)
  std::size_t agents = kMaxAgents;            // A
  std::size_t occupancy = 200;                // G: eval's canonical raster (200 x 200 at 0.5 m)
  bool answers = true;                        // the VLM answer tensors (proposal, answer_*, det_*, advice_*)

  constexpr bool has_bev() const noexcept { return channels > 0; }
  // Whether the shard holds tensor t (its group is there).
  constexpr bool has(ShardTensor t) const noexcept {
    switch (detail::kShardSpecs[static_cast<std::size_t>(t)].group) {
      case detail::ShardGroup::bev: return has_bev();
      case detail::ShardGroup::answer: return answers;
      case detail::ShardGroup::always: break;
    }
    return true;
  }
  constexpr std::size_t bev_cells() const noexcept { return mul_sat(mul_sat(channels, x), y); }
  constexpr std::size_t occupancy_cells() const noexcept {
    return mul_sat(mul_sat(static_cast<std::size_t>(kFutureSteps), occupancy), occupancy);
  }
  // The extent of dimension code d (detail::ShardDim) or of a literal.
  constexpr std::size_t extent(std::int32_t d) const noexcept {
    switch (d) {
      case detail::kDimN: return samples;
      case detail::kDimC: return channels;
      case detail::kDimX: return x;
      case detail::kDimY: return y;
      case detail::kDimL: return text;
      case detail::kDimA: return agents;
      case detail::kDimG: return occupancy;
      default: return static_cast<std::size_t>(d);
    }
  }

  static constexpr std::size_t mul_sat(std::size_t a, std::size_t b) noexcept {
    return b != 0 && a > std::numeric_limits<std::size_t>::max() / b ? std::numeric_limits<std::size_t>::max()
                                                                     : a * b;
  }
};

// The string metadata every shard carries besides "format" (docs/sim_shards.md).
struct ShardMeta {
  std::string_view channels;   // the BEV channel names as a JSON list, "[]" without BEV
  std::string_view grid;       // JSON: {"min": -50, "resolution": 0.5, "size": 200, "bev": {...}}
  std::string_view generator;  // e.g. "vdt_synth 1 (seed-begin 0, mix default, rig nuscenes)"
};

// One sample, as the writer takes it: ground truth in plain arrays (fill_ground_truth fills them
// from a Frame) and views of the BEV grid, the answer and the occupancy.
struct ShardSample {
  std::uint64_t seed = 0;
  std::int32_t scenario = -1;  // static_cast<int>(Scenario), or -1 (nuScenes)
  Span<const float> bev;       // C * X * Y, LSS layout (C, X, Y); empty when the shard has no BEV

  std::array<float, 2 * kFutureSteps> gt_path{};
  std::array<std::uint8_t, kFutureSteps> gt_valid{};
  std::array<float, 3 * kPastSteps> past_path{};  // x, y, yaw at -2.0 .. -0.5 s
  std::array<std::uint8_t, kPastSteps> past_valid{};  // 1 where the history exists (always in sim)
  std::array<float, 3> ego_status{};              // speed, accel, yaw_rate

  std::string_view answer_text;                   // the rendered answer, as the parser read it
  bool answer_ok = false;                         // parsed, with kFutureSteps waypoints
  const vlm::Response<float>* answer = nullptr;   // the parsed answer; read only when answer_ok

  std::array<float, kFutureSteps * kMaxAgents * kShardBoxFields> gt_boxes{};  // [T, A, 5]
  std::array<std::uint8_t, kMaxAgents> gt_box_class{};                        // BoxClass, 255 padding
  std::array<std::uint8_t, kFutureSteps * kMaxAgents> gt_box_valid{};         // [T, A]

  Span<const std::uint8_t> occupancy;  // T * G * G
};

namespace detail {

// The eval class of a vlm class, sensors.hpp's box_class (nuScenes' vehicle.* / human.* /
// movable_object.* split) without that header's camera dependencies; examples/synth.cpp
// static_asserts that the two agree on every class.
constexpr eval::BoxClass shard_box_class(vlm::ObjectClass c) noexcept {
  switch (c) {
    case vlm::ObjectClass::pedestrian: return eval::BoxClass::pedestrian;
    case vlm::ObjectClass::barrier:
    case vlm::ObjectClass::traffic_cone: return eval::BoxClass::other;
    default: return eval::BoxClass::vehicle;
  }
}

}  // namespace detail

// The ground-truth fields of `s` from a keyframe: seed, scenario, path and validity, history,
// ego status, and every agent's box at each future step (valid where the ego's future is).
inline void fill_ground_truth(const Frame& f, ShardSample& s) noexcept {
  constexpr auto T = static_cast<std::size_t>(kFutureSteps), P = static_cast<std::size_t>(kPastSteps);
  s.seed = f.seed;
  s.scenario = static_cast<std::int32_t>(f.scenario);
  for (std::size_t t = 0; t < T; ++t) {
    s.gt_path[2 * t] = static_cast<float>(f.future[t].x);
    s.gt_path[2 * t + 1] = static_cast<float>(f.future[t].y);
    s.gt_valid[t] = f.future_valid[t] != 0 ? 1 : 0;
  }
  for (std::size_t t = 0; t < P; ++t) {
    s.past_path[3 * t] = static_cast<float>(f.past[t].x);
    s.past_path[3 * t + 1] = static_cast<float>(f.past[t].y);
    s.past_path[3 * t + 2] = static_cast<float>(f.past[t].yaw);
    s.past_valid[t] = 1;  // the world warms up kPastSteps keyframes before the first Frame
  }
  s.ego_status = {static_cast<float>(f.speed), static_cast<float>(f.accel), static_cast<float>(f.yaw_rate)};
  const std::size_t n = f.n_agents < kMaxAgents ? f.n_agents : kMaxAgents;
  s.gt_boxes.fill(0.0f);
  s.gt_box_valid.fill(0);
  s.gt_box_class.fill(kShardNoBoxClass);
  for (std::size_t a = 0; a < n; ++a) {
    s.gt_box_class[a] = static_cast<std::uint8_t>(detail::shard_box_class(f.agents[a].cls));
    for (std::size_t t = 0; t < T; ++t) {
      const Agent& g = f.agents_future[t][a];
      float* b = &s.gt_boxes[(t * kMaxAgents + a) * kShardBoxFields];
      b[0] = static_cast<float>(g.x), b[1] = static_cast<float>(g.y), b[2] = static_cast<float>(g.yaw);
      b[3] = static_cast<float>(g.length), b[4] = static_cast<float>(g.width);
      s.gt_box_valid[t * kMaxAgents + a] = f.future_valid[t] != 0 ? 1 : 0;
    }
  }
}

// Gathers up to dims.samples samples and writes them as one shard. Typical use:
//   std::vector<unsigned char> storage(ShardWriter::storage_bytes(dims));
//   ShardWriter w;  VDT_TRY(w.reset(dims, {storage.data(), storage.size()}));
//   for (...) { VDT_TRY(w.add(sample)); if (w.full()) { VDT_TRY(w.write(sink, meta)); } }
// write() packs the answer texts to the longest one in place and starts the next shard (size 0).
class ShardWriter {
 public:
  // Bytes of storage reset() needs for these capacities; SIZE_MAX when they overflow.
  static std::size_t storage_bytes(const ShardDims& dims) noexcept {
    std::size_t total = 0;
    for (std::size_t k = 0; k < kNumShardTensors; ++k) {
      const std::size_t b = tensor_bytes(dims, k);
      if (b > kOverflow - 7) return kOverflow;
      const std::size_t rounded = (b + 7) / 8 * 8;
      if (total > kOverflow - rounded) return kOverflow;
      total += rounded;
    }
    return total;
  }

  Status reset(const ShardDims& dims, Span<unsigned char> storage) noexcept {
    size_ = 0;
    storage_ = {};
    if (dims.samples == 0) return Status(Errc::invalid_argument, "shard writer: capacity of 0 samples");
    if (dims.has_bev() && (dims.x == 0 || dims.y == 0)) {
      return Status(Errc::invalid_argument, "shard writer: a BEV grid of ", dims.channels, " x ", dims.x, " x ",
                    dims.y, " cells");
    }
    if (dims.bev_dtype != io::DType::f16 && dims.bev_dtype != io::DType::f32) {
      return Status(Errc::invalid_argument, "shard writer: bev dtype ", io::dtype_name(dims.bev_dtype),
                    ", expected F16 or F32");
    }
    if (dims.agents != kMaxAgents) {
      return Status(Errc::invalid_argument, "shard writer: ", dims.agents, " agents, the samples hold ", kMaxAgents);
    }
    if (dims.occupancy == 0 || (dims.answers && dims.text == 0)) {
      return Status(Errc::invalid_argument, "shard writer: occupancy ", dims.occupancy, " cells a side, text ",
                    dims.text, " bytes; both must be positive");
    }
    const std::size_t need = storage_bytes(dims);
    if (need == kOverflow) return Status(Errc::capacity_exceeded, "shard writer: the storage size overflows");
    if (storage.size() < need || storage.data() == nullptr) {
      return Status(Errc::capacity_exceeded, "shard writer: storage of ", storage.size(), " bytes, needs ", need);
    }
    dims_ = dims;
    storage_ = storage;
    std::size_t at = 0;
    for (std::size_t k = 0; k < kNumShardTensors; ++k) {
      offset_[k] = at;
      at += (tensor_bytes(dims, k) + 7) / 8 * 8;
    }
    return Status{};
  }

  const ShardDims& dims() const noexcept { return dims_; }
  std::size_t size() const noexcept { return size_; }
  bool full() const noexcept { return size_ == dims_.samples; }

  // Stores sample s at row size(). Refuses (naming the field) a full shard, a seed above 2^63-1
  // (the tensor is I64), a BEV or occupancy of the wrong size, a text past the capacity, an ok
  // answer without its parsed Response or with a path that is not kFutureSteps long, more
  // detections than kShardDetections.
  Status add(const ShardSample& s) noexcept {
    if (storage_.data() == nullptr) return Status(Errc::invalid_argument, "shard writer: add() before reset()");
    if (full()) return Status(Errc::capacity_exceeded, "shard writer: the shard holds ", size_, " samples already");
    if (s.seed > static_cast<std::uint64_t>(std::numeric_limits<std::int64_t>::max())) {
      return Status(Errc::invalid_argument, "shard sample ", s.seed, ": seed above 2^63-1 (stored as I64)");
    }
    if (s.bev.size() != (dims_.has_bev() ? dims_.bev_cells() : 0)) {
      return Status(Errc::shape_mismatch, "shard sample ", s.seed, ": bev has ", s.bev.size(), " values, expected ",
                    dims_.has_bev() ? dims_.bev_cells() : 0);
    }
    if (s.occupancy.size() != dims_.occupancy_cells()) {
      return Status(Errc::shape_mismatch, "shard sample ", s.seed, ": occupancy has ", s.occupancy.size(),
                    " cells, expected ", dims_.occupancy_cells());
    }
    if (!dims_.answers && (s.answer_ok || !s.answer_text.empty())) {
      return Status(Errc::invalid_argument, "shard sample ", s.seed, ": an answer, but the shard holds none");
    }
    if (s.answer_text.size() > dims_.text ||
        s.answer_text.size() > static_cast<std::size_t>(std::numeric_limits<std::int32_t>::max())) {
      return Status(Errc::capacity_exceeded, "shard sample ", s.seed, ": answer_text has ", s.answer_text.size(),
                    " bytes, the shard holds ", dims_.text);
    }
    if (s.answer_ok) {
      if (s.answer == nullptr) return Status(Errc::invalid_argument, "shard sample ", s.seed, ": answer_ok without an answer");
      if (s.answer->num_waypoints != static_cast<std::size_t>(kFutureSteps)) {
        return Status(Errc::shape_mismatch, "shard sample ", s.seed, ": proposal has ", s.answer->num_waypoints,
                      " waypoints, expected ", kFutureSteps);
      }
      if (s.answer->num_detections > kShardDetections) {
        return Status(Errc::capacity_exceeded, "shard sample ", s.seed, ": ", s.answer->num_detections,
                      " detections, the shard holds ", kShardDetections);
      }
    }
    for (std::size_t a = 0; a < kMaxAgents; ++a) {
      if (s.gt_box_class[a] > 2 && s.gt_box_class[a] != kShardNoBoxClass) {
        return Status(Errc::invalid_argument, "shard sample ", s.seed, ": gt_box_class[", a, "] is ",
                      static_cast<unsigned>(s.gt_box_class[a]), ", not a BoxClass or 255");
      }
    }
    const std::size_t i = size_;
    const std::int64_t seed = static_cast<std::int64_t>(s.seed);
    put(ShardTensor::seed, i, &seed, sizeof seed);
    put(ShardTensor::scenario, i, &s.scenario, sizeof s.scenario);
    if (dims_.has_bev()) put_bev(i, s.bev);
    put(ShardTensor::gt_path, i, s.gt_path.data(), sizeof s.gt_path);
    put(ShardTensor::gt_valid, i, s.gt_valid.data(), sizeof s.gt_valid);
    put(ShardTensor::past_path, i, s.past_path.data(), sizeof s.past_path);
    put(ShardTensor::past_valid, i, s.past_valid.data(), sizeof s.past_valid);
    put(ShardTensor::ego_status, i, s.ego_status.data(), sizeof s.ego_status);
    if (dims_.answers) put_answer(i, s);
    put(ShardTensor::gt_boxes, i, s.gt_boxes.data(), sizeof s.gt_boxes);
    put(ShardTensor::gt_box_class, i, s.gt_box_class.data(), sizeof s.gt_box_class);
    put(ShardTensor::gt_box_valid, i, s.gt_box_valid.data(), sizeof s.gt_box_valid);
    put(ShardTensor::occupancy, i, s.occupancy.data(), s.occupancy.size());
    ++size_;
    return Status{};
  }

  // The file size write() would produce for the samples so far.
  std::uint64_t file_size(const ShardMeta& meta) noexcept {
    Table t;
    io::MetadataEntry m[4];
    const std::size_t n = table(t, text_extent());
    return io::safetensors_size(t.data(), n, m, metadata(meta, m));
  }

  // Writes the shard through sink(const void*, std::size_t) -> bool (io::write_safetensors) and
  // starts the next one. An empty shard is refused.
  template <class Sink>
  Status write(Sink&& sink, const ShardMeta& meta) noexcept {
    if (size_ == 0) return Status(Errc::invalid_argument, "shard writer: no samples to write");
    const std::size_t l = text_extent();
    pack_text(l);
    Table t;
    io::MetadataEntry m[4];
    const std::size_t n = table(t, l);
    const Status s = io::write_safetensors(static_cast<Sink&&>(sink), t.data(), n, m, metadata(meta, m));
    size_ = 0;
    return s;
  }

 private:
  static constexpr std::size_t kOverflow = std::numeric_limits<std::size_t>::max();
  using Table = std::array<io::TensorInfo, kNumShardTensors>;

  static io::DType dtype(const ShardDims& d, std::size_t k) noexcept {
    return k == static_cast<std::size_t>(ShardTensor::bev) ? d.bev_dtype : detail::kShardSpecs[k].dtype;
  }
  static std::size_t tensor_bytes(const ShardDims& d, std::size_t k) noexcept {
    if (!d.has(static_cast<ShardTensor>(k))) return 0;
    const detail::ShardTensorSpec& spec = detail::kShardSpecs[k];
    std::size_t b = io::dtype_size(dtype(d, k));
    for (std::size_t r = 0; r < spec.rank; ++r) b = ShardDims::mul_sat(b, d.extent(spec.dims[r]));
    return b;
  }
  // Bytes of one sample's row of tensor k (at the writer's text capacity).
  std::size_t row_bytes(std::size_t k) const noexcept {
    ShardDims one = dims_;
    one.samples = 1;
    return tensor_bytes(one, k);
  }
  unsigned char* row(ShardTensor t, std::size_t i) noexcept {
    const auto k = static_cast<std::size_t>(t);
    return storage_.data() + offset_[k] + i * row_bytes(k);
  }
  void put(ShardTensor t, std::size_t i, const void* src, std::size_t bytes) noexcept {
    std::memcpy(row(t, i), src, bytes);
  }
  template <class T>
  void put_value(ShardTensor t, std::size_t i, std::size_t j, T v) noexcept {
    std::memcpy(row(t, i) + j * sizeof(T), &v, sizeof(T));
  }

  void put_bev(std::size_t i, Span<const float> bev) noexcept {
    if (dims_.bev_dtype == io::DType::f32) {
      put(ShardTensor::bev, i, bev.data(), bev.size() * sizeof(float));
      return;
    }
    unsigned char* out = row(ShardTensor::bev, i);
    for (std::size_t j = 0; j < bev.size(); ++j) {
      const std::uint16_t bits = detail::float_to_f16(bev[j]);
      const unsigned char le[2] = {static_cast<unsigned char>(bits & 0xFFU), static_cast<unsigned char>(bits >> 8)};
      std::memcpy(out + 2 * j, le, 2);
    }
  }

  void put_answer(std::size_t i, const ShardSample& s) noexcept {
    constexpr float nan = std::numeric_limits<float>::quiet_NaN();
    const std::size_t len = s.answer_text.size();
    unsigned char* text = row(ShardTensor::answer_text, i);
    if (len > 0) std::memcpy(text, s.answer_text.data(), len);
    std::memset(text + len, 0, dims_.text - len);
    put_value(ShardTensor::answer_len, i, 0, static_cast<std::int32_t>(len));
    put_value(ShardTensor::answer_ok, i, 0, static_cast<std::uint8_t>(s.answer_ok ? 1 : 0));
    const vlm::Response<float>* r = s.answer_ok ? s.answer : nullptr;
    for (std::size_t t = 0; t < static_cast<std::size_t>(kFutureSteps); ++t) {
      put_value(ShardTensor::proposal, i, 2 * t, r != nullptr ? r->path[t].x : nan);
      put_value(ShardTensor::proposal, i, 2 * t + 1, r != nullptr ? r->path[t].y : nan);
    }
    const std::size_t n = r != nullptr ? r->num_detections : 0;
    put_value(ShardTensor::det_count, i, 0, static_cast<std::int32_t>(n));
    for (std::size_t d = 0; d < kShardDetections; ++d) {
      const vlm::Detection<float>* det = d < n ? &r->detections[d] : nullptr;
      put_value(ShardTensor::det_class, i, d, det != nullptr ? static_cast<std::int32_t>(det->cls) : std::int32_t{-1});
      put_value(ShardTensor::det_xy, i, 2 * d, det != nullptr ? det->x : nan);
      put_value(ShardTensor::det_xy, i, 2 * d + 1, det != nullptr ? det->y : nan);
      put_value(ShardTensor::det_distance, i, d, det != nullptr && det->has_distance ? det->distance : nan);
      put_value(ShardTensor::det_heading, i, d, det != nullptr && det->has_heading ? det->heading : nan);
      for (std::size_t k = 0; k < 3; ++k) {
        put_value(ShardTensor::det_size, i, 3 * d + k, det != nullptr && k < det->size_dims ? det->size[k] : nan);
      }
    }
    put_value(ShardTensor::advice_speed, i, 0,
              r != nullptr ? static_cast<std::int32_t>(r->advice.speed) : std::int32_t{-1});
    put_value(ShardTensor::advice_direction, i, 0,
              r != nullptr ? static_cast<std::int32_t>(r->advice.direction) : std::int32_t{-1});
  }

  // L: the longest answer of the shard (at least 1, so the tensor is never empty).
  std::size_t text_extent() const noexcept {
    std::size_t l = 1;
    if (!dims_.answers) return l;
    for (std::size_t i = 0; i < size_; ++i) {
      std::int32_t len = 0;
      std::memcpy(&len, storage_.data() + offset_[static_cast<std::size_t>(ShardTensor::answer_len)] + 4 * i, 4);
      if (static_cast<std::size_t>(len) > l) l = static_cast<std::size_t>(len);
    }
    return l;
  }
  // Rows of dims_.text bytes -> rows of l bytes, front to back (each row moves down or stays).
  void pack_text(std::size_t l) noexcept {
    if (!dims_.answers) return;
    unsigned char* base = storage_.data() + offset_[static_cast<std::size_t>(ShardTensor::answer_text)];
    for (std::size_t i = 1; i < size_; ++i) std::memmove(base + i * l, base + i * dims_.text, l);
  }

  // The shard's tensor table for size() samples and text extent l (answer_text's bytes are the
  // file's only after pack_text(l); safetensors_size reads none).
  std::size_t table(Table& t, std::size_t l) const noexcept {
    ShardDims d = dims_;
    d.samples = size_;
    d.text = l;
    std::size_t n = 0;
    for (std::size_t k = 0; k < kNumShardTensors; ++k) {
      if (!d.has(static_cast<ShardTensor>(k))) continue;
      const detail::ShardTensorSpec& spec = detail::kShardSpecs[k];
      io::TensorInfo& e = t[n++];
      e = io::TensorInfo{};
      e.name = spec.name;
      e.dtype = dtype(d, k);
      e.rank = spec.rank;
      for (std::size_t r = 0; r < spec.rank; ++r) e.shape[r] = d.extent(spec.dims[r]);
      e.nbytes = tensor_bytes(d, k);
      e.data = storage_.data() + offset_[k];
    }
    return n;
  }
  static std::size_t metadata(const ShardMeta& meta, io::MetadataEntry (&m)[4]) noexcept {
    m[0] = {"format", kShardFormat};
    m[1] = {"channels", meta.channels};
    m[2] = {"grid", meta.grid};
    m[3] = {"generator", meta.generator};
    return 4;
  }

  ShardDims dims_{};
  Span<unsigned char> storage_{};
  std::size_t size_ = 0;
  std::size_t offset_[kNumShardTensors] = {};
};

// A shard read back: the extents found (text = L, the longest answer) and each tensor's view
// (bev is null in a shard without BEV, e.g. from the nuScenes converter).
struct ShardView {
  ShardDims dims{};
  std::array<const io::TensorInfo*, kNumShardTensors> tensors{};

  const io::TensorInfo* operator[](ShardTensor t) const noexcept { return tensors[static_cast<std::size_t>(t)]; }
  bool has_bev() const noexcept { return (*this)[ShardTensor::bev] != nullptr; }
  bool has_answers() const noexcept { return (*this)[ShardTensor::proposal] != nullptr; }
};

// Binds a parsed safetensors file to the shard layout: __metadata__ "format" must be
// "vdt-sim-shard-1"; every tensor must be present except the optional groups, bev and the answer
// tensors, each of which is there whole or not at all; each has its dtype and rank, the free
// extents (N, C, X, Y, L, A, G) agree between tensors, the literal ones (T = 6, D = 32, ...) are
// the layout's. Extra tensors are refused (a newer layout). Errors name the tensor and both shapes.
inline Status read_shard(const io::SafetensorsFile& file, ShardView& out) noexcept {
  out = ShardView{};
  char format[64];
  if (!file.metadata_value("format", format, sizeof format)) {
    return Status(Errc::parse_error, "shard: no __metadata__ \"format\" (expected \"", kShardFormat, "\")");
  }
  if (std::string_view(format) != kShardFormat) {
    return Status(Errc::unsupported, "shard: format '", std::string_view(format), "', expected '", kShardFormat, "'");
  }
  for (const io::TensorInfo& t : file.archive) {
    bool known = false;
    for (const detail::ShardTensorSpec& spec : detail::kShardSpecs) known = known || t.name_equals(spec.name);
    if (!known) return Status(Errc::invalid_argument, "shard: unexpected tensor '", t.name, "'");
  }
  // The free extents, taken from the first tensor that has each, then checked everywhere.
  constexpr std::int32_t kFree = 7;
  std::uint64_t found[kFree + 1] = {};
  bool have[kFree + 1] = {};
  constexpr const char* free_names[kFree + 1] = {"", "N", "C", "X", "Y", "L", "A", "G"};
  for (std::size_t k = 0; k < kNumShardTensors; ++k) {
    const detail::ShardTensorSpec& spec = detail::kShardSpecs[k];
    const io::TensorInfo* t = file.archive.find(spec.name);
    const bool is_bev = k == static_cast<std::size_t>(ShardTensor::bev);
    // An optional group is there when its first tensor is (bev alone; proposal for the answer).
    const bool optional = spec.group == detail::ShardGroup::bev ||
                          (spec.group == detail::ShardGroup::answer && file.archive.find("proposal") == nullptr);
    if (t == nullptr) {
      if (optional) continue;
      return Status(Errc::invalid_argument, "shard: tensor '", spec.name, "' is missing",
                    spec.group == detail::ShardGroup::answer ? " (the answer tensors come all or none)" : "");
    }
    if (spec.group == detail::ShardGroup::answer && optional) {
      return Status(Errc::invalid_argument, "shard: tensor '", spec.name,
                    "' without 'proposal' (the answer tensors come all or none)");
    }
    const bool dtype_ok = is_bev ? (t->dtype == io::DType::f16 || t->dtype == io::DType::f32) : t->dtype == spec.dtype;
    if (!dtype_ok) {
      return Status(Errc::invalid_argument, "shard: tensor '", spec.name, "' has dtype ", io::dtype_name(t->dtype),
                    ", expected ", is_bev ? "F16 or F32" : io::dtype_name(spec.dtype));
    }
    if (t->rank != spec.rank) {
      return Status(Errc::shape_mismatch, "shard: tensor '", spec.name, "' has rank ", t->rank, ", expected ",
                    spec.rank);
    }
    for (std::size_t r = 0; r < spec.rank; ++r) {
      const std::int32_t d = spec.dims[r];
      const std::uint64_t got = t->shape[r];
      if (d >= 0) {
        if (got != static_cast<std::uint64_t>(d)) {
          return Status(Errc::shape_mismatch, "shard: tensor '", spec.name, "' has extent ", got, " at dimension ",
                        r, ", expected ", d);
        }
        continue;
      }
      const auto f = static_cast<std::size_t>(-d);
      if (!have[f]) {
        have[f] = true;
        found[f] = got;
      } else if (found[f] != got) {
        return Status(Errc::shape_mismatch, "shard: tensor '", spec.name, "' has ", free_names[f], " = ", got,
                      " at dimension ", r, ", other tensors ", found[f]);
      }
    }
    out.tensors[k] = t;
  }
  if (found[1] == 0) return Status(Errc::invalid_argument, "shard: 0 samples");
  if (have[2] && (found[2] == 0 || found[3] == 0 || found[4] == 0)) {
    return Status(Errc::shape_mismatch, "shard: tensor 'bev' has an empty grid");
  }
  ShardDims& d = out.dims;
  d.samples = static_cast<std::size_t>(found[1]);
  d.channels = static_cast<std::size_t>(found[2]);
  d.x = static_cast<std::size_t>(found[3]);
  d.y = static_cast<std::size_t>(found[4]);
  d.bev_dtype = out.has_bev() ? out[ShardTensor::bev]->dtype : io::DType::f16;
  d.answers = out.has_answers();
  d.text = out.has_answers() ? static_cast<std::size_t>(found[5]) : 0;
  d.agents = static_cast<std::size_t>(found[6]);
  d.occupancy = static_cast<std::size_t>(found[7]);
  return Status{};
}

namespace detail {

// Element i of an integer shard tensor (U8 or I32, little-endian, any alignment).
inline std::int64_t shard_int(const io::TensorInfo& t, std::uint64_t i) noexcept {
  if (t.dtype == io::DType::u8) return t.bytes()[i];
  const unsigned char* p = t.bytes() + 4 * i;
  const std::uint32_t u = static_cast<std::uint32_t>(p[0]) | static_cast<std::uint32_t>(p[1]) << 8 |
                          static_cast<std::uint32_t>(p[2]) << 16 | static_cast<std::uint32_t>(p[3]) << 24;
  return static_cast<std::int32_t>(u);
}

// Every element of t (samples x per) in [lo, hi] or equal to `extra`; out_of_range naming the
// tensor, the sample and the value otherwise.
inline Status check_shard_range(const io::TensorInfo& t, std::uint64_t per, std::int64_t lo, std::int64_t hi,
                                std::int64_t extra = std::numeric_limits<std::int64_t>::min()) noexcept {
  const std::uint64_t n = t.numel();
  for (std::uint64_t i = 0; i < n; ++i) {
    const std::int64_t v = shard_int(t, i);
    if ((v < lo || v > hi) && v != extra) {
      Status s(Errc::out_of_range, "shard: tensor '", t.name, "' sample ", i / per, " holds ", v, ", expected ", lo,
               " .. ", hi);
      if (extra != std::numeric_limits<std::int64_t>::min()) s.append(" or ", extra);
      return s;
    }
  }
  return Status{};
}

}  // namespace detail

// The integer contents of a shard read_shard() accepted: masks and answer_ok 0 or 1, occupancy 0
// or 1, gt_box_class a BoxClass or 255, answer_len within L, det_count within D with det_class a
// vlm class below it and -1 from it on, advice indices or -1 exactly when the answer is broken.
// O(size of the shard), no allocation. Floats are not checked (NaN is meaningful in them).
inline Status check_shard_values(const ShardView& v) noexcept {
  const std::uint64_t n = v.dims.samples, T = kFutureSteps, A = v.dims.agents, G = v.dims.occupancy;
  VDT_TRY(detail::check_shard_range(*v[ShardTensor::gt_valid], T, 0, 1));
  VDT_TRY(detail::check_shard_range(*v[ShardTensor::past_valid], kPastSteps, 0, 1));
  VDT_TRY(detail::check_shard_range(*v[ShardTensor::gt_box_valid], T * A, 0, 1));
  VDT_TRY(detail::check_shard_range(*v[ShardTensor::gt_box_class], A, 0, 2, kShardNoBoxClass));
  VDT_TRY(detail::check_shard_range(*v[ShardTensor::occupancy], T * G * G, 0, 1));
  if (!v.has_answers()) return Status{};
  VDT_TRY(detail::check_shard_range(*v[ShardTensor::answer_ok], 1, 0, 1));
  VDT_TRY(detail::check_shard_range(*v[ShardTensor::answer_len], 1, 0, static_cast<std::int64_t>(v.dims.text)));
  VDT_TRY(detail::check_shard_range(*v[ShardTensor::det_count], 1, 0, static_cast<std::int64_t>(kShardDetections)));
  VDT_TRY(detail::check_shard_range(*v[ShardTensor::det_class], kShardDetections, 0,
                                    static_cast<std::int64_t>(vlm::num_classes) - 1, -1));
  VDT_TRY(detail::check_shard_range(*v[ShardTensor::advice_speed], 1, 0, static_cast<std::int64_t>(vlm::num_speeds) - 1, -1));
  VDT_TRY(detail::check_shard_range(*v[ShardTensor::advice_direction], 1, 0,
                                    static_cast<std::int64_t>(vlm::num_directions) - 1, -1));
  for (std::uint64_t i = 0; i < n; ++i) {
    const bool ok = detail::shard_int(*v[ShardTensor::answer_ok], i) == 1;
    const std::int64_t count = detail::shard_int(*v[ShardTensor::det_count], i);
    const std::int64_t speed = detail::shard_int(*v[ShardTensor::advice_speed], i);
    const std::int64_t direction = detail::shard_int(*v[ShardTensor::advice_direction], i);
    if (ok ? speed < 0 || direction < 0 : speed != -1 || direction != -1 || count != 0) {
      return Status(Errc::invalid_argument, "shard: sample ", i, " has answer_ok ", ok ? 1 : 0, ", det_count ", count,
                    ", advice ", speed, " ", direction,
                    " (a parsed answer has advice, a broken one neither detections nor advice)");
    }
    for (std::uint64_t d = 0; d < kShardDetections; ++d) {
      const bool used = static_cast<std::int64_t>(d) < count;
      if ((detail::shard_int(*v[ShardTensor::det_class], i * kShardDetections + d) >= 0) != used) {
        return Status(Errc::invalid_argument, "shard: sample ", i, " det_class[", d, "] is ",
                      detail::shard_int(*v[ShardTensor::det_class], i * kShardDetections + d), " with det_count ",
                      count, " (classes below det_count, -1 from it on)");
      }
    }
  }
  return Status{};
}

}  // namespace vdt::sim
