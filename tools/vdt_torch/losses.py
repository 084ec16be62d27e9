"""The planner's training loss, Eq. 2 of VDT-Auto (§II-D), in torch (autograd), batched.

    L = MSE(path, gt) + MSE(cumsum(path), cumsum(gt))

read with the paper's "cumulative sum of the waypoints" sentence: the second term compares the
cumulative sums along the path (the printed sum over j = 1..n, taken at every j). Both MSEs are
torch's F.mse_loss with reduction "mean": the mean over every element of the [..., n, 2] tensors
(2n per path, times the batch). `path` and `gt` are in the path representation `repr`:

    "deltas"    r_j = a_j - a_{j-1} (a_{-1} = 0): cumsum(r) are the positions, so the second term
                is the position error and the first the step error;
    "absolute"  r_j = a_j: the second term weighs early waypoints more (they enter every later sum).

eq2_loss_from_waypoints() takes absolute waypoints a (metres, [..., n, 2]) and puts both into the
representation first, so that training on absolute targets and evaluation in C++
(include/vdt/planner/loss.hpp, planner::eq2_loss) compute the same number. The C++ side is checked
against this module by tools/gen_planner_loss_reference.py.
"""
import torch
import torch.nn.functional as F

REPRS = ("deltas", "absolute")


def to_repr(waypoints, repr="deltas"):
    """Absolute waypoints [..., n, 2] in the representation `repr` (differentiable)."""
    if repr not in REPRS:
        raise ValueError(f"repr is {repr!r}, not one of {REPRS}")
    if waypoints.dim() < 2 or waypoints.shape[-1] != 2:
        raise ValueError(f"waypoints have shape {tuple(waypoints.shape)}, expected [..., n, 2]")
    if repr == "absolute":
        return waypoints
    first = waypoints[..., :1, :]
    return torch.cat([first, waypoints[..., 1:, :] - waypoints[..., :-1, :]], dim=-2)


def eq2_terms(path, gt):
    """(mse, cumsum_mse) of Eq. 2 for paths [..., n, 2] already in their representation."""
    if path.shape != gt.shape:
        raise ValueError(f"path has shape {tuple(path.shape)}, gt {tuple(gt.shape)}")
    if path.dim() < 2 or path.shape[-1] != 2 or path.shape[-2] < 1:
        raise ValueError(f"paths have shape {tuple(path.shape)}, expected [..., n, 2] with n >= 1")
    mse = F.mse_loss(path, gt, reduction="mean")
    cumsum_mse = F.mse_loss(torch.cumsum(path, dim=-2), torch.cumsum(gt, dim=-2), reduction="mean")
    return mse, cumsum_mse


def eq2_loss(path, gt):
    """Eq. 2, mse + cumsum_mse, for paths [..., n, 2] in their representation (a scalar tensor)."""
    mse, cumsum_mse = eq2_terms(path, gt)
    return mse + cumsum_mse


def eq2_terms_from_waypoints(pred, gt, repr="deltas"):
    """(mse, cumsum_mse) for absolute waypoints [..., n, 2], both put into `repr` first."""
    return eq2_terms(to_repr(pred, repr), to_repr(gt, repr))


def eq2_loss_from_waypoints(pred, gt, repr="deltas"):
    """Eq. 2 for absolute waypoints [..., n, 2] in the representation `repr`."""
    mse, cumsum_mse = eq2_terms_from_waypoints(pred, gt, repr)
    return mse + cumsum_mse
