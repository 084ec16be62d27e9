// firmware.cpp - the C API of vdt_firmware.h: the shipped planner sim_planner as firmware holds it.
//
// Built with VDT_FREESTANDING=1, VDT_NN_PACKED_WEIGHTS=0 and VDT_NN_PLAIN_KERNELS=1 (the only
// translation unit that includes vdt), -fno-exceptions -fno-rtti, -ffp-contract=off: the same
// flags on x86-64, aarch64 and the Cortex-M7 (CMakeLists.txt says why each). What that buys
// (docs/embedding.md):
// - the weights stay where the compiler put them, in the read-only arrays of the generated header
//   models/sim_planner_weights.hpp (flash on a microcontroller): the policy is Borrowed, bind()
//   points its parameter views at them, and products run on torch's layout, so no packed copy;
// - every buffer is a static object below: the policy (views, the prepared schedules and
//   modulation tables), its workspace and the parsed response. Nothing is allocated, and nothing
//   of the hosted C library is linked (tests/firmware/check_image.py proves it on the image).
#include <cmath>
#include <cstddef>
#include <cstring>
#include <string_view>

#include <vdt/vdt.hpp>

#include "sim_planner.hpp"
#include "sim_planner_weights.hpp"
#include "vdt_firmware.h"

#if !VDT_FREESTANDING || VDT_NN_PACKED_WEIGHTS || !VDT_NN_PLAIN_KERNELS
#error "examples/firmware is built with VDT_FREESTANDING=1 VDT_NN_PACKED_WEIGHTS=0 VDT_NN_PLAIN_KERNELS=1 (its CMakeLists.txt)"
#endif

namespace {

// The shipped model's configuration, holding views instead of copies, for one plan at a time.
struct FirmwareConfig : vdt::models::SimPlannerConfig {
  using storage = vdt::nn::Borrowed;
  static constexpr int max_batch = 1;
};
using Policy = vdt::planner::Policy<FirmwareConfig>;
constexpr std::size_t kWaypoints = static_cast<std::size_t>(Policy::waypoints);
static_assert(VDT_FW_WAYPOINTS == Policy::waypoints && VDT_FW_BEV_CHANNELS == FirmwareConfig::bev_channels &&
                  VDT_FW_BEV_NX == FirmwareConfig::bev_nx && VDT_FW_BEV_NY == FirmwareConfig::bev_ny,
              "vdt_firmware.h states the compiled configuration");
static_assert(VDT_FW_MESSAGE_CAPACITY == VDT_STATUS_MESSAGE_CAPACITY, "vdt_firmware.h: the message capacity");

Policy policy;
alignas(64) float workspace_storage[Policy::workspace_size()];
Policy::Response response;
bool ready = false;

int fail(const vdt::Status& s, char* message, std::size_t capacity) noexcept {
  if (message != nullptr && capacity > 0) {
    const std::size_t n = s.message_size() < capacity - 1 ? s.message_size() : capacity - 1;
    std::memcpy(message, s.message(), n);
    message[n] = '\0';
  }
  return VDT_FW_ERROR;
}

void clear(char* message, std::size_t capacity) noexcept {
  if (message != nullptr && capacity > 0) message[0] = '\0';
}

vdt::Status init() noexcept {
  const vdt::io::Archive& archive = vdt::models::sim_planner_weights::archive;
  vdt::io::BindReport<4> report;
  VDT_TRY(vdt::io::bind(policy, archive, vdt::models::kPolicyPrefix, report));
  const vdt::io::TensorInfo* sigma = archive.find(vdt::models::kSigmaStartTensor);
  if (sigma == nullptr || sigma->numel() != 1) {
    return vdt::Status(vdt::Errc::invalid_argument, "the weights have no one-value ", vdt::models::kSigmaStartTensor);
  }
  vdt::planner::PolicyOptions options;  // everything else as the model was trained (models/MODEL_CARD.md)
  VDT_TRY(sigma->copy_to(&options.sigma_start, 1));
  return policy.prepare(options);
}

}  // namespace

extern "C" int vdt_fw_init(char* message, size_t message_capacity) {
  ready = false;
  const vdt::Status s = init();
  if (!s.is_ok()) return fail(s, message, message_capacity);
  ready = true;
  clear(message, message_capacity);
  return VDT_FW_OK;
}

extern "C" int vdt_fw_plan(const float* bev, size_t bev_size, const char* answer, size_t answer_size, float ego_speed,
                           float* waypoints, size_t waypoints_size, char* message, size_t message_capacity) {
  using vdt::Errc;
  using vdt::Status;
  if (!ready) return fail(Status(Errc::invalid_argument, "vdt_fw_plan: vdt_fw_init has not succeeded"), message, message_capacity);
  if (bev == nullptr || waypoints == nullptr || (answer == nullptr && answer_size > 0)) {
    return fail(Status(Errc::invalid_argument, "vdt_fw_plan: a null bev, waypoints or answer pointer"), message,
                message_capacity);
  }
  if (waypoints_size != 2 * kWaypoints) {
    return fail(Status(Errc::invalid_argument, "vdt_fw_plan: waypoints holds ", waypoints_size, " floats, the plan is ",
                       2 * kWaypoints),
                message, message_capacity);
  }
  if (!std::isfinite(ego_speed)) {
    return fail(Status(Errc::invalid_argument, "vdt_fw_plan: ego_speed is ", ego_speed), message, message_capacity);
  }
  int rc = VDT_FW_OK;
  vdt::vlm::ParseOptions options;
  options.waypoints = kWaypoints;  // exactly the plan's waypoints, as planner::Pipeline::parse
  const Status parsed = vdt::vlm::parse(std::string_view(answer, answer_size), response, options);
  if (!parsed.is_ok()) {
    // As in training (docs/training.md): constant velocity, the default advice, no detections.
    fail(parsed, message, message_capacity);
    response = Policy::Response{};
    response.num_waypoints = kWaypoints;
    for (std::size_t t = 0; t < kWaypoints; ++t) response.path[t] = {ego_speed * 0.5f * static_cast<float>(t + 1), 0.0f};
    rc = VDT_FW_FALLBACK;
  }
  float proposal[2 * kWaypoints];
  for (std::size_t t = 0; t < kWaypoints; ++t) {
    proposal[2 * t] = response.path[t].x;
    proposal[2 * t + 1] = response.path[t].y;
  }
  Policy::Inputs in;
  in.bev_grid = vdt::Span<const float>(bev, bev_size);
  in.response = &response;
  in.proposal = vdt::Span<const float>(proposal, 2 * kWaypoints);
  float plan[2 * kWaypoints];
  vdt::Workspace<float> ws(vdt::Span<float>(workspace_storage, Policy::workspace_size()));
  const Status planned = policy.plan(in, Policy::Plan{vdt::Span<float>(plan, 2 * kWaypoints)}, ws);
  if (!planned.is_ok()) return fail(planned, message, message_capacity);
  std::memcpy(waypoints, plan, sizeof plan);
  if (rc == VDT_FW_OK) clear(message, message_capacity);
  return rc;
}
