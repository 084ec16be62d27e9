// planner::Policy against the torch mirror (tools/gen_planner_reference.py), float: every switch
// combination of the paper's ablation (TSE, CAF, CAP, BFC) with the exponential integrator, DDIM,
// the absolute path representation and the external context, each case checked stage by stage
// (schedules, condition tokens, plan, trajectory, plan with noise, the batch; policy_reference.hpp).
#include "policy_reference.hpp"

namespace pr = planner_reference;
using vdt::planner::ContextSource;
using vdt::planner::PathRepr;
using vdt::planner::SchedulerKind;
using Scalar = float;

#define VDT_PLANNER_COMBO(tse, caf, cap, bfc) \
  TEST_CASE("planner parity f32: tse" #tse "_caf" #caf "_cap" #cap "_bfc" #bfc) { \
    pr::check_case<pr::Tiny<Scalar, (tse == 1), (caf == 1), (cap == 1), (bfc == 1)>>("tse" #tse "_caf" #caf "_cap" #cap "_bfc" #bfc); \
  }

VDT_PLANNER_COMBO(0, 0, 0, 0)
VDT_PLANNER_COMBO(0, 0, 0, 1)
VDT_PLANNER_COMBO(0, 0, 1, 0)
VDT_PLANNER_COMBO(0, 0, 1, 1)
VDT_PLANNER_COMBO(0, 1, 0, 0)
VDT_PLANNER_COMBO(0, 1, 0, 1)
VDT_PLANNER_COMBO(0, 1, 1, 0)
VDT_PLANNER_COMBO(0, 1, 1, 1)
VDT_PLANNER_COMBO(1, 0, 0, 0)
VDT_PLANNER_COMBO(1, 0, 0, 1)
VDT_PLANNER_COMBO(1, 0, 1, 0)
VDT_PLANNER_COMBO(1, 0, 1, 1)
VDT_PLANNER_COMBO(1, 1, 0, 0)
VDT_PLANNER_COMBO(1, 1, 0, 1)
VDT_PLANNER_COMBO(1, 1, 1, 0)
VDT_PLANNER_COMBO(1, 1, 1, 1)

TEST_CASE("planner parity f32: ddim_all (DDIM, sample prediction, truncated start)") {
  pr::check_case<pr::Tiny<Scalar, true, true, true, true, SchedulerKind::ddim>>("ddim_all");
}
TEST_CASE("planner parity f32: abs_all (absolute path representation)") {
  pr::check_case<pr::Tiny<Scalar, true, true, true, true, SchedulerKind::exponential_integrator, PathRepr::absolute>>("abs_all");
}
TEST_CASE("planner parity f32: ext_all (external context embeddings)") {
  pr::check_case<pr::Tiny<Scalar, true, true, true, true, SchedulerKind::exponential_integrator, PathRepr::deltas,
                          ContextSource::external>>("ext_all");
}

// Borrowed storage (views into the bound file) against Owned, bit for bit, on the all-on case.
struct BorrowedTiny : pr::Tiny<Scalar, true, true, true, true> {
  using storage = vdt::nn::Borrowed;
};
TEST_CASE("planner f32: a Borrowed policy bound through io::bind plans as the Owned one (bit for bit without packed weights)") {
  pr::check_borrowed<pr::Tiny<Scalar, true, true, true, true>, BorrowedTiny>("tse1_caf1_cap1_bfc1");
}
TEST_CASE("planner f32: the external context's refusals (code and message)") {
  pr::check_external_refusals<pr::Tiny<Scalar, true, true, true, true, SchedulerKind::exponential_integrator,
                                       PathRepr::deltas, ContextSource::external>>();
}
