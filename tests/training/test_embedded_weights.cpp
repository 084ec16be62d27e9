// training.embedded_header: the committed models/sim_planner_weights.hpp (vdt_embed_weights of the
// shipped weights) and models/sim_planner.safetensors hold the same tensors - names, dtypes,
// shapes and bytes, checked from each side - and each binds Policy<SimPlannerConfig> completely
// (every policy.* tensor a weight, every weight found, shapes as the config's), with the same values.
// The safetensors path comes from the test command (VDT_SHIPPED_WEIGHTS) so that a missing file fails
// here rather than at configure time. That the header is what vdt_embed_weights writes today is the
// ctest training.embedded_header_fresh (tests/training/training_checks.py header-fresh).
#include <cstdlib>
#include <cstring>
#include <memory>
#include <string_view>

#include <doctest/doctest.h>

#include "sim_planner.hpp"
#include "sim_planner_weights.hpp"
#include "vdt/io.hpp"
#include "vdt/planner/policy.hpp"

namespace {

namespace weights = vdt::models::sim_planner_weights;
using Policy = vdt::planner::Policy<vdt::models::SimPlannerConfig>;

const char* shipped_path() {
  const char* p = std::getenv("VDT_SHIPPED_WEIGHTS");
  REQUIRE_MESSAGE(p != nullptr, "set VDT_SHIPPED_WEIGHTS to models/sim_planner.safetensors");
  return p;
}

struct Shipped {
  vdt::io::FileBuffer buffer;
  vdt::io::SafetensorsArchive<256> st;
};

std::unique_ptr<Shipped> open_shipped() {
  auto s = std::make_unique<Shipped>();
  const char* path = shipped_path();
  auto f = vdt::io::FileBuffer::read(path);
  INFO(path);
  REQUIRE_MESSAGE(f.has_value(), f.status().message());
  s->buffer = std::move(*f);
  const vdt::Status st = s->st.open(s->buffer.data(), s->buffer.size());
  REQUIRE_MESSAGE(st.is_ok(), st.message());
  return s;
}

const vdt::io::TensorInfo* find(const vdt::io::Archive& a, const vdt::io::TensorInfo& t) {
  for (const vdt::io::TensorInfo& c : a) {
    if (t.name_equals(c.name)) return &c;
  }
  return nullptr;
}

// t (of one side) has an equal twin in `other`: dtype, shape, byte count and bytes.
void check_twin(const vdt::io::TensorInfo& t, const vdt::io::Archive& other) {
  INFO(t.name);
  const vdt::io::TensorInfo* e = find(other, t);
  REQUIRE(e != nullptr);
  CHECK(e->dtype == t.dtype);
  REQUIRE(e->rank == t.rank);
  for (std::size_t d = 0; d < t.rank; ++d) CHECK(e->shape[d] == t.shape[d]);
  REQUIRE(e->nbytes == t.nbytes);
  if (t.nbytes > 0) CHECK(std::memcmp(e->data, t.data, static_cast<std::size_t>(t.nbytes)) == 0);
}

void bind_ok(Policy& policy, const vdt::io::Archive& archive) {
  vdt::io::BindReport<> report;
  const vdt::Status s = vdt::io::bind(policy, archive, vdt::models::kPolicyPrefix, report);
  REQUIRE_MESSAGE(s.is_ok(), s.message());
}

}  // namespace

TEST_CASE("the embedded header and the shipped safetensors hold the same tensors, both ways") {
  const auto shipped = open_shipped();
  const vdt::io::Archive& file = shipped->st.archive();
  REQUIRE(file.count == weights::archive.count);
  CHECK(weights::archive.panel_width == file.panel_width);
  for (const vdt::io::TensorInfo& t : file) check_twin(t, weights::archive);
  for (const vdt::io::TensorInfo& t : weights::archive) check_twin(t, file);
  // The contract's extra tensor: the noise level the model was trained for.
  const vdt::io::TensorInfo* s = weights::archive.find(vdt::models::kSigmaStartTensor);
  REQUIRE(s != nullptr);
  CHECK(s->dtype == vdt::io::DType::f64);
  CHECK(s->numel() == 1);
}

TEST_CASE("Policy<SimPlannerConfig> binds from the header and from the file, to the same weights") {
  const auto shipped = open_shipped();
  auto from_header = std::make_unique<Policy>();
  auto from_file = std::make_unique<Policy>();
  bind_ok(*from_header, weights::archive);
  bind_ok(*from_file, shipped->st.archive());
  // Every weight slot equal: visit both policies in step (the same order by construction). The
  // visitors are noexcept: they record and report through a Status, never a throwing REQUIRE.
  constexpr std::size_t kMaxSlots = 4096;
  std::unique_ptr<const float*[]> header_slots(new const float*[kMaxSlots]);
  std::unique_ptr<std::size_t[]> sizes(new std::size_t[kMaxSlots]);
  std::size_t checked = 0;
  const vdt::Status a = from_header->visit_weights([&](std::string_view, const float* data, vdt::nn::WeightShape shape) {
    if (checked == kMaxSlots) return vdt::Status(vdt::Errc::capacity_exceeded, "more than 4096 weight slots");
    header_slots[checked] = data;
    sizes[checked++] = static_cast<std::size_t>(shape.numel());
    return vdt::Status{};
  });
  REQUIRE_MESSAGE(a.is_ok(), a.message());
  REQUIRE(checked > 0);
  std::size_t k = 0, differing = 0;
  const vdt::Status b = from_file->visit_weights([&](std::string_view name, const float* data, vdt::nn::WeightShape shape) {
    const auto n = static_cast<std::size_t>(shape.numel());
    if (k == checked || sizes[k] != n) return vdt::Status(vdt::Errc::shape_mismatch, "slot ", k, " '", name, "' differs");
    if (std::memcmp(header_slots[k], data, n * sizeof(float)) != 0) ++differing;
    ++k;
    return vdt::Status{};
  });
  REQUIRE_MESSAGE(b.is_ok(), b.message());
  CHECK(differing == 0);
  CHECK(k == checked);
}
