"""Export a state_dict to safetensors for vdt: in torch's layout, or pre-packed for linear_nt.

The pre-packed layout is the panel layout of include/vdt/nn/gemm.hpp (nn::PackedWeights): for a
Linear weight W [N x K] and panel width NR, the flat buffer holds, for each full panel
b < N // NR, for p < K, for t < NR: W[b*NR + t, p]; then W's rows (N // NR) * NR .. N - 1
unchanged, row-major. The tensor keeps W's shape [N, K] and dtype, so a C++ module binds the
buffer directly as its packed copy and reads the unpacked tail rows from the same pointer.

Packed: every nn.Linear weight, and attention's qkv.weight / in_proj_weight as three [D x D]
row blocks (W_q, W_k, W_v) each packed on its own and concatenated, as the C++ attention keeps
them. Not packed: biases, norms, pos_embed, embeddings, convolutions, BatchNorm. BatchNorm's
num_batches_tracked (a step counter, not a weight) is left out of every file.
File metadata: {"vdt.layout": "packed", "vdt.panel_width": "<NR>"}, or {"vdt.layout": "torch"}
for torch's layout (a file without "vdt.layout" is also in torch's layout).

NR is the C++ build's nn::panel_width<S>: two SIMD packets of S (float: 8 with SSE/NEON, 16 with
AVX2, 32 with AVX-512; double: 4, 8, 16).

Command line: `python3 tools/export_weights.py --help` (or `python3 -m vdt_torch` from tools/).
"""
import argparse
import fnmatch
import json
import os
import sys

import numpy as np
import torch
from torch import nn

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import vdt_io  # noqa: E402

from . import modules  # noqa: E402

LAYOUT_KEY, PANEL_KEY = "vdt.layout", "vdt.panel_width"


# ---- the panel layout ---------------------------------------------------------------------------

def pack_panels(w, nr):
    """W [N, K] in the panel layout of width nr: same shape and dtype, new element order."""
    w = np.asarray(w)
    if w.ndim != 2:
        raise ValueError(f"pack_panels: a Linear weight is 2-D, got shape {w.shape}")
    if nr <= 0:
        raise ValueError(f"pack_panels: panel width must be positive, got {nr}")
    n, k = w.shape
    full = (n // nr) * nr
    panels = w[:full].reshape(n // nr, nr, k).transpose(0, 2, 1)  # [b, p, t] = W[b*nr + t, p]
    return np.concatenate([panels.reshape(-1), w[full:].reshape(-1)]).reshape(n, k)


def unpack_panels(packed, nr):
    """The inverse of pack_panels."""
    packed = np.asarray(packed)
    n, k = packed.shape
    full = (n // nr) * nr
    flat = packed.reshape(-1)
    rows = flat[:full * k].reshape(n // nr, k, nr).transpose(0, 2, 1).reshape(full, k)
    return np.concatenate([rows, flat[full * k:].reshape(n - full, k)])


def pack_blocks(w, nr, blocks=1):
    """W's `blocks` equal row blocks (q, k, v for blocks = 3), each packed as its own matrix."""
    w = np.asarray(w)
    if w.ndim != 2 or w.shape[0] % blocks:
        raise ValueError(f"pack_blocks: {blocks} row blocks of a {list(w.shape)} weight")
    return np.concatenate([pack_panels(b, nr) for b in np.split(w, blocks)])


def unpack_blocks(packed, nr, blocks=1):
    return np.concatenate([unpack_panels(b, nr) for b in np.split(np.asarray(packed), blocks)])


# ---- which tensors are packed -------------------------------------------------------------------

def packed_weights(module):
    """{state_dict name: row blocks} of the weights `module` uses through linear_nt: every
    nn.Linear (3 blocks for timm Attention's qkv) and every MultiheadAttention in_proj_weight."""
    out, qkv = {}, set()
    for prefix, m in module.named_modules():
        pre = prefix + "." if prefix else ""
        if isinstance(m, modules.Attention):
            qkv.add(pre + "qkv.weight")
        if isinstance(m, nn.MultiheadAttention):
            if m.in_proj_weight is None:
                raise ValueError(f"{prefix or 'module'}: MultiheadAttention with separate q/k/v weights "
                                 "(kdim or vdim != embed_dim) has no C++ counterpart")
            out[pre + "in_proj_weight"] = 3
        elif isinstance(m, nn.Linear):
            out[pre + "weight"] = 1
    for name in qkv:
        out[name] = 3
    return out


def packed_weights_by_name(shapes, keep=()):
    """The same choice from names alone, for a checkpoint without its module: every 2-D tensor
    whose name ends in "weight" (qkv.weight and in_proj_weight as 3 blocks), except the names
    matching a glob in `keep` (an nn.Embedding table is 2-D too: keep it with --keep '*embed*')."""
    out = {}
    for name, shape in shapes.items():
        if len(shape) != 2 or not name.endswith("weight") or any(fnmatch.fnmatchcase(name, g) for g in keep):
            continue
        out[name] = 3 if name.endswith("qkv.weight") or name.endswith("in_proj_weight") else 1
    return out


def pack_state_dict(tensors, panel_width, packed):
    """tensors {name: ndarray} with the names in `packed` ({name: blocks}) in the panel layout."""
    missing = sorted(set(packed) - set(tensors))
    if missing:
        raise KeyError(f"pack_state_dict: no tensor {missing[0]!r} (of {len(missing)} packed names missing)")
    return {k: pack_blocks(v, panel_width, packed[k]) if k in packed else v for k, v in tensors.items()}


def layout_metadata(panel_width=None):
    if panel_width is None:
        return {LAYOUT_KEY: "torch"}
    return {LAYOUT_KEY: "packed", PANEL_KEY: str(int(panel_width))}


# ---- files --------------------------------------------------------------------------------------

# state_dict entries that are not weights: BatchNorm's step counter (used only for momentum=None
# training). No vdt module binds them, and a strict bind reports them as unexpected.
TORCH_ONLY = ("num_batches_tracked",)


def is_torch_only(name):
    return name.rsplit(".", 1)[-1] in TORCH_ONLY


def to_numpy(state_dict, dtype=None):
    """{name: tensor or ndarray} -> {name: contiguous ndarray} without the TORCH_ONLY entries,
    floats converted to dtype if given (bfloat16 becomes float32 otherwise)."""
    out = {}
    for k, v in state_dict.items():
        if is_torch_only(k):
            continue
        if isinstance(v, torch.Tensor):
            v = v.detach().cpu()
            a = (v.float() if v.dtype == torch.bfloat16 else v).numpy()  # numpy has no bfloat16
        else:
            a = np.asarray(v)
        if dtype is not None and a.dtype.kind == "f":
            a = a.astype(dtype)
        out[k] = np.ascontiguousarray(a)
    return out


def save_state_dict(path, state_dict, panel_width=None, module=None, keep=(), prefix="", dtype=None, metadata=None):
    """Writes state_dict to path as safetensors: torch's layout, or packed with panel_width (the
    packed names from `module` when given, else from packed_weights_by_name), with the layout
    metadata and `metadata` ({str: str}, e.g. vdt.planner.config). Returns the names written in
    the panel layout."""
    tensors = to_numpy(state_dict, dtype)
    packed = {}
    if panel_width is not None:
        packed = packed_weights(module) if module is not None else \
            packed_weights_by_name({k: v.shape for k, v in tensors.items()}, keep)
        tensors = pack_state_dict(tensors, panel_width, packed)
    tensors = {prefix + k: v for k, v in tensors.items()}
    vdt_io.save_file(path, tensors, dict(metadata or {}, **layout_metadata(panel_width)))
    return sorted(prefix + k for k in packed)


def load_state_dict(path, module=None, prefix="", keep=()):
    """The torch-layout state_dict {name: torch.Tensor} of a file save_state_dict wrote, packed
    or not, with `prefix` removed (names without it are left out): a packed file is unpacked
    with the packed names of `module` (else packed_weights_by_name with `keep`), so
    module.load_state_dict(load_state_dict(path, module)) reads an exported file back."""
    tensors, meta = vdt_io.load_file(path)
    tensors = {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}
    layout = (meta or {}).get(LAYOUT_KEY, "torch")
    if layout == "packed":
        nr = int(meta[PANEL_KEY])
        packed = packed_weights(module) if module is not None else \
            packed_weights_by_name({k: v.shape for k, v in tensors.items()}, keep)
        tensors = {k: unpack_blocks(v, nr, packed[k]) if k in packed else v for k, v in tensors.items()}
    elif layout != "torch":
        raise ValueError(f"{path}: vdt.layout is {layout!r}, neither 'torch' nor 'packed'")
    return {k: torch.from_numpy(np.array(v)) for k, v in tensors.items()}


def load_checkpoint(path, key=None):
    """{name: ndarray} from a .safetensors (torch layout), .npz, or torch .pt/.pth/.bin file (a
    state_dict, an nn.Module, or a dict holding one under `key` or "state_dict")."""
    if path.endswith(".safetensors"):
        tensors, meta = vdt_io.load_file(path)
        if (meta or {}).get(LAYOUT_KEY, "torch") != "torch":
            raise ValueError(f"{path}: vdt.layout is {meta[LAYOUT_KEY]!r}; export from the torch-layout file")
        return tensors
    if path.endswith(".npz"):
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    obj = torch.load(path, map_location="cpu")
    if isinstance(obj, nn.Module):
        obj = obj.state_dict()
    if key is not None:
        if key not in obj:
            raise KeyError(f"{path}: no key {key!r} (keys: {', '.join(map(str, obj))})")
        obj = obj[key]
    elif not all(isinstance(v, torch.Tensor) for v in obj.values()):
        if "state_dict" not in obj:
            raise ValueError(f"{path}: not a state_dict; pick one with --key (keys: {', '.join(map(str, obj))})")
        obj = obj["state_dict"]
    return to_numpy(obj)


def dit_config_of(shapes):
    """The vdt_torch.DiT arguments a state_dict's shapes imply (heads = 1: heads change no
    shape), or None if it is not a DiT state_dict."""
    if "x_embedder.weight" not in shapes or "pos_embed" not in shapes:
        return None
    hidden, in_channels = shapes["x_embedder.weight"]
    depth = 0
    while f"blocks.{depth}.adaLN_modulation.1.weight" in shapes:
        depth += 1
    if depth == 0:
        return None
    return dict(in_channels=in_channels, tokens=shapes["pos_embed"][1], hidden=hidden, heads=1, depth=depth,
                mlp_hidden=shapes["blocks.0.mlp.fc1.weight"][0], out_channels=shapes["final_layer.linear.weight"][0],
                frequency_embedding_size=shapes["t_embedder.mlp.0.weight"][1],
                cross_attention="blocks.0.cross_attn.in_proj_weight" in shapes)


def random_dit(config, seed=0, std=0.1, dtype=torch.float32):
    """A vdt_torch.DiT(**config) with N(0, std^2) weights from torch.Generator seed `seed`."""
    model = modules.DiT(**config)
    modules.randomise(model, torch.Generator().manual_seed(seed), std)
    return model.to(dtype).eval()


# ---- command line -------------------------------------------------------------------------------

DTYPES = {"f32": (np.float32, torch.float32), "f64": (np.float64, torch.float64)}


def _add_dit_config(p):
    g = p.add_argument_group("DiT config (vdt_torch.DiT / nn::DiT<Config>)")
    for name in ("in-channels", "tokens", "hidden", "heads", "depth", "mlp-hidden", "out-channels"):
        g.add_argument("--" + name, type=int, required=True)
    g.add_argument("--frequency-embedding-size", type=int, default=256)
    g.add_argument("--no-cross-attention", action="store_true", help="DiTBlock instead of CrossDiTBlock")


def _dit_config(a):
    return dict(in_channels=a.in_channels, tokens=a.tokens, hidden=a.hidden, heads=a.heads, depth=a.depth,
                mlp_hidden=a.mlp_hidden, out_channels=a.out_channels,
                frequency_embedding_size=a.frequency_embedding_size, cross_attention=not a.no_cross_attention)


def _add_output(p):
    p.add_argument("--panel-width", type=int, metavar="NR",
                   help="write the packed layout for this nn::panel_width (default: torch's layout)")
    p.add_argument("--prefix", default="", help="prepended to every name (the C++ bind prefix)")


# ---- the planner policy (vdt_torch.planner) -----------------------------------------------------

PLANNER_CONFIG_KEY = "vdt.planner.config"


def planner_config(text):
    """A PlannerConfig from --config: a JSON object (inline, or the path of a file holding one)
    whose fields override vdt::planner::DefaultConfig's defaults."""
    from . import planner
    if text is None:
        return planner.PlannerConfig()
    if not text.lstrip().startswith("{"):
        with open(text) as f:
            text = f.read()
    try:
        fields = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"--config is not JSON: {e}") from None
    return planner.PlannerConfig.from_json(fields)


def save_policy(path, policy, panel_width=None, prefix=""):
    """A Policy's state_dict as safetensors with metadata vdt.planner.config = its config's JSON."""
    return save_state_dict(path, policy.state_dict(), panel_width, policy, prefix=prefix,
                           metadata={PLANNER_CONFIG_KEY: policy.config.to_json()})


def load_policy(path, prefix="", config=None):
    """The Policy of a file save_policy wrote (its config from the metadata unless given)."""
    from . import planner
    _, meta = vdt_io.load_file(path)
    if config is None:
        if PLANNER_CONFIG_KEY not in (meta or {}):
            raise ValueError(f"{path}: no {PLANNER_CONFIG_KEY} metadata; give --config")
        config = planner.PlannerConfig.from_json(meta[PLANNER_CONFIG_KEY])
    policy = planner.Policy(config)
    policy.load_state_dict({k: v.to(policy.dtype) if v.is_floating_point() else v
                            for k, v in load_state_dict(path, policy, prefix).items()}, strict=True)
    return policy.eval()


def main(argv=None):
    ap = argparse.ArgumentParser(prog="export_weights.py", description=__doc__.split("\n\n")[0],
                                 epilog="See tools/README.md and docs/nn.md.")
    sub = ap.add_subparsers(dest="cmd", required=True)

    e = sub.add_parser("export", help="convert a checkpoint to safetensors (torch layout or packed)")
    e.add_argument("input", help=".pt/.pth/.bin state_dict, .safetensors (torch layout) or .npz")
    e.add_argument("output", help="the .safetensors to write")
    _add_output(e)
    e.add_argument("--dtype", choices=DTYPES, help="convert floating tensors (default: keep)")
    e.add_argument("--key", help="the state_dict's key inside a .pt dict (e.g. ema, model)")
    e.add_argument("--strip-prefix", default="", help="removed from names that start with it (e.g. module.)")
    e.add_argument("--keep", action="append", default=[], metavar="GLOB",
                   help="2-D weights not to pack (non-DiT checkpoints; e.g. '*embedding*')")

    r = sub.add_parser("random-dit", help="a seeded random vdt_torch.DiT, for tests and demos")
    r.add_argument("output")
    _add_dit_config(r)
    _add_output(r)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--std", type=float, default=0.1, help="weights ~ N(0, std^2) (default 0.1)")
    r.add_argument("--dtype", choices=DTYPES, default="f32")
    r.add_argument("--example", metavar="PATH", help="also write inputs x, t, context and output y here")
    r.add_argument("--batch", type=int, default=3)
    r.add_argument("--cond-tokens", type=int, default=10)

    n = sub.add_parser("names", help="print a DiT config's state_dict names and shapes, one a line")
    _add_dit_config(n)

    rp = sub.add_parser("random-policy", help="a seeded random vdt_torch.planner.Policy (metadata vdt.planner.config)")
    rp.add_argument("--out", required=True, help="the .safetensors to write")
    rp.add_argument("--config", help="JSON (inline or a file) overriding planner::DefaultConfig's fields")
    rp.add_argument("--seed", type=int, default=0)
    rp.add_argument("--std", type=float, default=0.1, help="weights ~ N(0, std^2) (default 0.1)")
    _add_output(rp)

    pn = sub.add_parser("policy-names", help="print a planner config's state_dict names and shapes, one a line")
    pn.add_argument("--config", help="JSON (inline or a file) overriding planner::DefaultConfig's fields")

    ts = sub.add_parser("torchscript", help="the frozen TorchScript plan of a Policy (the benchmark peer)")
    ts.add_argument("--out", required=True, help="the .pt to write (torch.jit.save of the frozen module)")
    ts.add_argument("--weights", help="a random-policy / save_policy .safetensors (default: a random policy)")
    ts.add_argument("--config", help="JSON (inline or a file); default the weights' metadata or DefaultConfig")
    ts.add_argument("--seed", type=int, default=0, help="the random policy's seed (without --weights)")
    ts.add_argument("--std", type=float, default=0.1)
    ts.add_argument("--prefix", default="", help="the weights' name prefix")
    ts.add_argument("--sigma-start", type=float, default=0.5)
    ts.add_argument("--order", type=int, choices=(1, 2), default=2)
    ts.add_argument("--example", metavar="PATH",
                    help="also write the inputs bev_tokens, ctx_tokens, proposal and the output waypoints here")
    ts.add_argument("--time", type=int, default=0, metavar="N",
                    help="also time N eager and N frozen plans on one thread (median ms per plan)")

    a = ap.parse_args(argv)
    if a.cmd == "random-policy":
        from . import planner
        policy = planner.random_policy(planner_config(a.config), a.seed, a.std)
        packed = save_policy(a.out, policy, a.panel_width, a.prefix)
        layout = (f"packed, panel width {a.panel_width}, {len(packed)} tensors packed" if a.panel_width
                  else "torch layout")
        print(f"{a.out}: {layout}")
        return 0
    if a.cmd == "policy-names":
        from . import planner
        for k, v in planner.Policy(planner_config(a.config)).state_dict().items():
            print(k, "x".join(map(str, v.shape)))
        return 0
    if a.cmd == "torchscript":
        from . import planner
        if a.weights:
            policy = load_policy(a.weights, a.prefix, planner_config(a.config) if a.config else None)
        else:
            policy = planner.random_policy(planner_config(a.config), a.seed, a.std)
        options = planner.PolicyOptions(sigma_start=a.sigma_start, order=a.order)
        inputs = planner.example_inputs(policy, a.seed + 1)
        frozen, err = planner.export_torchscript(policy, a.out, inputs, options)
        if a.example:
            with torch.no_grad():
                y = frozen(*inputs)
            vdt_io.save_file(a.example, to_numpy(dict(zip(("bev_tokens", "ctx_tokens", "proposal"), inputs),
                                                      waypoints=y)))
        print(f"{a.out}: frozen TorchScript plan, {policy.config.steps} steps, max |frozen - eager| = {err:.3g}")
        if a.time > 0:
            eager, frozen_ms = planner.time_plans(policy, frozen, inputs, options, a.time)
            print(f"one thread, median of {a.time}: eager Policy plan {eager:.2f} ms, "
                  f"frozen TorchScript {frozen_ms:.2f} ms")
        return 0
    if a.cmd == "names":
        for k, v in modules.DiT(**_dit_config(a)).state_dict().items():
            print(k, "x".join(map(str, v.shape)))
        return 0
    if a.cmd == "random-dit":
        np_dtype, dtype = DTYPES[a.dtype]
        model = random_dit(_dit_config(a), a.seed, a.std, dtype)
        packed = save_state_dict(a.output, model.state_dict(), a.panel_width, model, prefix=a.prefix)
        if a.example:
            gen = torch.Generator().manual_seed(a.seed + 1)
            x = torch.randn(a.batch, a.tokens, a.in_channels, generator=gen, dtype=torch.float64).to(dtype)
            t = (torch.rand(a.batch, generator=gen, dtype=torch.float64) * 1000).to(dtype)
            ins = dict(x=x, t=t)
            if not a.no_cross_attention:
                ins["context"] = torch.randn(a.batch, a.cond_tokens, a.hidden, generator=gen,
                                             dtype=torch.float64).to(dtype)
            with torch.no_grad():
                ins["y"] = model(x, t, ins.get("context"))
            vdt_io.save_file(a.example, to_numpy(ins, np_dtype))
    else:
        tensors = load_checkpoint(a.input, a.key)
        if a.strip_prefix:
            tensors = {k[len(a.strip_prefix):] if k.startswith(a.strip_prefix) else k: v for k, v in tensors.items()}
        module = None
        config = dit_config_of({k: v.shape for k, v in tensors.items()})
        if config is not None:  # check the names and shapes against the mirror before writing
            module = modules.DiT(**config)
            module.load_state_dict({k: torch.from_numpy(np.array(v)) for k, v in tensors.items()}, strict=True)
        packed = save_state_dict(a.output, tensors, a.panel_width, module, a.keep, a.prefix,
                                 DTYPES[a.dtype][0] if a.dtype else None)
    layout = f"packed, panel width {a.panel_width}, {len(packed)} tensors packed" if a.panel_width else "torch layout"
    print(f"{a.output}: {layout}")
    return 0


def cli(argv=None):
    """main() with its errors as one line on stderr and exit status 1 (no traceback)."""
    try:
        return main(argv)
    except (ValueError, KeyError, RuntimeError, OSError) as e:
        print(f"export_weights.py: error: {e}", file=sys.stderr)
        return 1
