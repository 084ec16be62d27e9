#!/usr/bin/python3
"""Parity data for vdt/planner/loss.hpp (Eq. 2 of VDT-Auto) from the mirror, tools/vdt_torch/losses.py.

usage: gen_planner_loss_reference.py OUT_DIR

Writes OUT_DIR/<case>.<f32|f64>.safetensors: the inputs "pred" and "gt" [paths, n, 2] in that
dtype, "y.terms" = [mse, cumsum_mse, total] computed by the mirror in that dtype, and "y64.terms"
computed by the mirror in float64 from the same (rounded) inputs, which is what the C++ float
result (double accumulation, one final rounding) is compared with. Metadata: "input" =
"waypoints" (absolute waypoints, eq2_loss_from_waypoints) or "repr" (eq2_loss on representations),
"repr" = deltas | absolute, "waypoints" = n.

Before writing, the mirror checks itself (and the script fails if a check does):
  - torch.autograd.gradcheck of eq2_loss_from_waypoints in float64 for both representations;
  - under deltas, the cumulative-sum term equals the MSE of the absolute positions;
  - a batch's loss is the mean of its paths' losses (equal path lengths, F.mse_loss "mean").
It prints how far the mirror's own float32 result is from its float64 result, for information.
"""
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import vdt_io  # noqa: E402
from vdt_torch import losses  # noqa: E402

torch.set_num_threads(1)


def driving_paths(gen, paths, n, scale):
    """Plausible absolute paths [paths, n, 2]: forward steps of ~scale/n metres, some lateral drift."""
    steps = torch.stack([scale / n * (1 + 0.3 * torch.rand(paths, n, generator=gen, dtype=torch.float64)),
                         0.4 * torch.randn(paths, n, generator=gen, dtype=torch.float64)], dim=-1)
    return torch.cumsum(steps, dim=-2)


def cases(gen):
    """(name, input kind, repr, pred, gt) in float64."""
    gt = driving_paths(gen, 1, 6, 12.0)
    yield "one_deltas", "waypoints", "deltas", gt + 0.5 * torch.randn(gt.shape, generator=gen, dtype=torch.float64), gt
    gt = driving_paths(gen, 1, 6, 12.0)
    yield "one_absolute", "waypoints", "absolute", gt + 0.5 * torch.randn(gt.shape, generator=gen,
                                                                          dtype=torch.float64), gt
    gt = driving_paths(gen, 4, 6, 15.0)
    yield "batch_deltas", "waypoints", "deltas", gt + torch.randn(gt.shape, generator=gen, dtype=torch.float64), gt
    gt = driving_paths(gen, 3, 8, 20.0)
    yield "batch_absolute_n8", "waypoints", "absolute", gt + torch.randn(gt.shape, generator=gen,
                                                                         dtype=torch.float64), gt
    # Far from the origin with small errors: the differences cancel most of the magnitude.
    gt = 40.0 + driving_paths(gen, 2, 6, 10.0)
    yield "far_small_error", "waypoints", "deltas", gt + 0.05 * torch.randn(gt.shape, generator=gen,
                                                                            dtype=torch.float64), gt
    # Representations given directly (normalised-space values), a batch of 5.
    a = torch.randn(5, 6, 2, generator=gen, dtype=torch.float64)
    yield "repr_batch", "repr", "deltas", a, torch.randn(5, 6, 2, generator=gen, dtype=torch.float64)
    gt = driving_paths(gen, 2, 6, 12.0)
    yield "equal", "waypoints", "deltas", gt.clone(), gt


def terms(kind, repr, pred, gt):
    if kind == "waypoints":
        mse, cmse = losses.eq2_terms_from_waypoints(pred, gt, repr)
    else:
        mse, cmse = losses.eq2_terms(pred, gt)
    return torch.stack([mse, cmse, mse + cmse])


def self_checks(gen):
    for repr in losses.REPRS:
        pred = driving_paths(gen, 3, 6, 12.0).requires_grad_(True)
        gt = driving_paths(gen, 3, 6, 12.0)
        if not torch.autograd.gradcheck(lambda p: losses.eq2_loss_from_waypoints(p, gt, repr), (pred,)):
            raise SystemExit(f"gradcheck failed for {repr}")
    pred, gt = driving_paths(gen, 4, 6, 12.0), driving_paths(gen, 4, 6, 12.0)
    _, cmse = losses.eq2_terms_from_waypoints(pred, gt, "deltas")
    pos = torch.nn.functional.mse_loss(pred, gt)
    if not torch.allclose(cmse, pos, rtol=1e-13, atol=0):
        raise SystemExit(f"deltas: cumsum term {cmse.item()} is not the position MSE {pos.item()}")
    whole = losses.eq2_loss_from_waypoints(pred, gt, "absolute")
    parts = torch.stack([losses.eq2_loss_from_waypoints(pred[k], gt[k], "absolute") for k in range(4)]).mean()
    if not torch.allclose(whole, parts, rtol=1e-13, atol=0):
        raise SystemExit(f"batch loss {whole.item()} is not the mean of the paths' losses {parts.item()}")


def main(out):
    os.makedirs(out, exist_ok=True)
    gen = torch.Generator().manual_seed(1616)
    self_checks(gen)
    count, worst = 0, 0.0
    for name, kind, repr, pred, gt in cases(gen):
        meta = {"input": kind, "repr": repr, "waypoints": str(pred.shape[-2])}
        for dtype, tag in ((torch.float32, "f32"), (torch.float64, "f64")):
            p, g = pred.to(dtype), gt.to(dtype)
            y = terms(kind, repr, p, g)
            y64 = terms(kind, repr, p.double(), g.double())
            if dtype == torch.float32 and y64[2] > 0:
                worst = max(worst, ((y.double() - y64).abs() / y64.abs().clamp_min(1e-300)).max().item())
            vdt_io.save_file(os.path.join(out, f"{name}.{tag}.safetensors"),
                             {"pred": p.numpy(), "gt": g.numpy(), "y.terms": y.numpy(), "y64.terms": y64.numpy()},
                             metadata=meta)
            count += 1
    print(f"{count} planner loss reference files in {out}; mirror self-checks passed; "
          f"the mirror's float32 terms are within {worst:.2e} relative of its float64 terms")
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    sys.exit(main(sys.argv[1]))
