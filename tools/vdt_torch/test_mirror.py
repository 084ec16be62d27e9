"""Tests of vdt_torch: the packed layout, the binding names, batching and the exporter.

Run from tools/: /usr/bin/python3 -m vdt_torch.test_mirror [--reference DIR] (ctest: nn.vdt_torch,
with DIR the output of gen_nn_reference.py).
"""
import math
import os
import sys
import tempfile
import unittest

import numpy as np
import torch
from torch import nn

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import vdt_io  # noqa: E402
import vdt_torch  # noqa: E402
from vdt_torch import export  # noqa: E402

torch.set_num_threads(1)

# The composite's state_dict as nn::DiT<Config> binds it (issue 12 item 8), for depth 2.
BLOCK_NAMES = ["attn.qkv.weight", "attn.qkv.bias", "attn.proj.weight", "attn.proj.bias",
               "cross_attn.in_proj_weight", "cross_attn.in_proj_bias", "cross_attn.out_proj.weight",
               "cross_attn.out_proj.bias", "mlp.fc1.weight", "mlp.fc1.bias", "mlp.fc2.weight", "mlp.fc2.bias",
               "adaLN_modulation.1.weight", "adaLN_modulation.1.bias"]
DIT_NAMES = (["x_embedder.weight", "x_embedder.bias", "pos_embed", "t_embedder.mlp.0.weight", "t_embedder.mlp.0.bias",
              "t_embedder.mlp.2.weight", "t_embedder.mlp.2.bias"]
             + [f"blocks.{i}.{n}" for i in range(2) for n in BLOCK_NAMES]
             + ["final_layer.linear.weight", "final_layer.linear.bias", "final_layer.adaLN_modulation.1.weight",
                "final_layer.adaLN_modulation.1.bias"])
CONFIG = dict(in_channels=2, tokens=6, hidden=64, heads=4, depth=2, mlp_hidden=256, out_channels=2)


def packed_by_formula(w, nr):
    """The layout of nn::PackedWeights::pack, element by element (gemm.hpp): panel b holds
    W[b*NR + t][p] at [p*NR + t], then the rows past the last full panel, row-major."""
    n, k = w.shape
    flat = np.empty(n * k, dtype=w.dtype)
    panels = n // nr
    for b in range(panels):
        for p in range(k):
            for t in range(nr):
                flat[b * k * nr + p * nr + t] = w[b * nr + t, p]
    flat[panels * nr * k:] = w[panels * nr:].reshape(-1)
    return flat


def random_dit(cross=True, seed=5):
    return export.random_dit(dict(CONFIG, cross_attention=cross), seed=seed, dtype=torch.float64)


class PackedLayout(unittest.TestCase):
    def test_matches_the_formula(self):
        for n, k, nr in ((37, 5, 8), (16, 3, 16), (3, 4, 8), (64, 64, 4), (40, 7, 32), (33, 2, 16)):
            w = np.arange(n * k, dtype=np.float64).reshape(n, k) + 0.25  # distinct values: a permutation shows
            p = export.pack_panels(w, nr)
            self.assertEqual(p.shape, w.shape)
            self.assertEqual(p.dtype, w.dtype)
            np.testing.assert_array_equal(p.reshape(-1), packed_by_formula(w, nr), err_msg=f"{n}x{k} NR {nr}")

    def test_round_trip(self):
        rng = np.random.default_rng(1)
        for n, k, nr in ((37, 5, 8), (3, 4, 8), (192, 64, 16), (7, 1, 4)):
            for dtype in (np.float32, np.float64):
                w = rng.standard_normal((n, k)).astype(dtype)
                np.testing.assert_array_equal(export.unpack_panels(export.pack_panels(w, nr), nr), w)
                np.testing.assert_array_equal(export.unpack_blocks(export.pack_blocks(w, nr, 1), nr), w)

    def test_qkv_blocks_are_packed_one_by_one(self):
        d, nr = 12, 8  # D not a multiple of NR: packing [3D x D] whole would differ
        w = np.arange(3 * d * d, dtype=np.float32).reshape(3 * d, d)
        p = export.pack_blocks(w, nr, 3)
        for i in range(3):
            np.testing.assert_array_equal(p[i * d:(i + 1) * d].reshape(-1), packed_by_formula(w[i * d:(i + 1) * d], nr))
        self.assertFalse(np.array_equal(p, export.pack_panels(w, nr)))
        np.testing.assert_array_equal(export.unpack_blocks(p, nr, 3), w)

    def test_bad_input(self):
        with self.assertRaisesRegex(ValueError, "2-D"):
            export.pack_panels(np.zeros(8), 4)
        with self.assertRaisesRegex(ValueError, "positive"):
            export.pack_panels(np.zeros((8, 2)), 0)
        with self.assertRaisesRegex(ValueError, "3 row blocks"):
            export.pack_blocks(np.zeros((8, 2)), 4, 3)
        with self.assertRaisesRegex(KeyError, "x.weight"):
            export.pack_state_dict({"y.weight": np.zeros((4, 4))}, 4, {"x.weight": 1})


class Names(unittest.TestCase):
    def test_dit_state_dict_names(self):
        sd = vdt_torch.DiT(**CONFIG).state_dict()
        self.assertEqual(sorted(sd), sorted(DIT_NAMES))
        shapes = {k: tuple(v.shape) for k, v in sd.items()}
        self.assertEqual(shapes["pos_embed"], (1, 6, 64))
        self.assertEqual(shapes["x_embedder.weight"], (64, 2))
        self.assertEqual(shapes["t_embedder.mlp.0.weight"], (64, 256))
        self.assertEqual(shapes["blocks.1.cross_attn.in_proj_weight"], (192, 64))
        self.assertEqual(shapes["blocks.0.mlp.fc1.weight"], (256, 64))
        self.assertEqual(shapes["blocks.0.adaLN_modulation.1.weight"], (9 * 64, 64))
        self.assertEqual(shapes["final_layer.linear.weight"], (2, 64))
        self.assertEqual(shapes["final_layer.adaLN_modulation.1.weight"], (128, 64))

    def test_dit_without_cross_attention(self):
        sd = vdt_torch.DiT(**CONFIG, cross_attention=False).state_dict()
        self.assertEqual(sorted(sd), sorted(n for n in DIT_NAMES if ".cross_attn." not in n))
        self.assertEqual(tuple(sd["blocks.0.adaLN_modulation.1.weight"].shape), (6 * 64, 64))

    def test_blocks_bind_the_cpp_names(self):
        self.assertEqual(sorted(vdt_torch.Mlp(8, 16).state_dict()), ["fc1.bias", "fc1.weight", "fc2.bias", "fc2.weight"])
        self.assertEqual(sorted(vdt_torch.Attention(8, 2).state_dict()), ["proj.bias", "proj.weight", "qkv.bias", "qkv.weight"])
        self.assertEqual(sorted(vdt_torch.TimestepEmbedder(8, 16).state_dict()),
                         ["mlp.0.bias", "mlp.0.weight", "mlp.2.bias", "mlp.2.weight"])
        self.assertEqual(sorted(vdt_torch.FinalLayer(8, 2).state_dict()),
                         ["adaLN_modulation.1.bias", "adaLN_modulation.1.weight", "linear.bias", "linear.weight"])

    def test_packed_names(self):
        packed = export.packed_weights(vdt_torch.DiT(**CONFIG))
        expect = {n: 3 if n.endswith("qkv.weight") or n.endswith("in_proj_weight") else 1
                  for n in DIT_NAMES if n.endswith("weight")}
        self.assertEqual(packed, expect)
        shapes = {k: tuple(v.shape) for k, v in vdt_torch.DiT(**CONFIG).state_dict().items()}
        self.assertEqual(export.packed_weights_by_name(shapes), expect)
        emb = nn.Sequential(nn.Embedding(10, 4), nn.Linear(4, 4))
        self.assertEqual(export.packed_weights(emb), {"1.weight": 1})
        shapes = {k: tuple(v.shape) for k, v in emb.state_dict().items()}
        self.assertEqual(export.packed_weights_by_name(shapes, keep=["0.*"]), {"1.weight": 1})


class Batched(unittest.TestCase):
    """A batch of B items equals B calls on one item each (attention stays inside its item)."""
    B, T, D, NC = 3, 5, 16, 7

    def setUp(self):
        g = torch.Generator().manual_seed(11)
        self.x = torch.randn(self.B, self.T, self.D, generator=g, dtype=torch.float64)
        self.c = torch.randn(self.B, self.D, generator=g, dtype=torch.float64)
        self.cond = torch.randn(self.B, self.NC, self.D, generator=g, dtype=torch.float64)
        self.gen = g

    def check(self, batched, per_item):
        self.assertGreater(float(batched.abs().max()), 1e-3)  # not a zero output
        for b in range(self.B):
            torch.testing.assert_close(batched[b], per_item(b), rtol=1e-12, atol=1e-12)

    def module(self, m):
        return vdt_torch.randomise(m, self.gen, 0.3).double().eval()

    @torch.no_grad()
    def test_blocks(self):
        x, c, cond = self.x, self.c, self.cond
        a = self.module(vdt_torch.Attention(self.D, 4))
        self.check(a(x), lambda b: a(x[b]))
        blk = self.module(vdt_torch.DiTBlock(self.D, 4, 24))
        self.check(blk(x, c), lambda b: blk(x[b], c[b]))
        fin = self.module(vdt_torch.FinalLayer(self.D, 3))
        self.check(fin(x, c), lambda b: fin(x[b], c[b]))
        cross = self.module(vdt_torch.CrossDiTBlock(self.D, 4))
        self.check(cross(x, c, cond), lambda b: cross(x[b], c[b], cond[b]))
        self.check(cross(x, c, cond[:1]), lambda b: cross(x[b], c[b], cond[0]))  # shared condition tokens

    @torch.no_grad()
    def test_timm_attention_is_torch_mha(self):
        """One weight layout, two spellings: timm's Attention with qkv/proj equals torch's
        MultiheadAttention given the same rows, with and without masks."""
        a = self.module(vdt_torch.Attention(self.D, 4))
        mha = nn.MultiheadAttention(self.D, 4, batch_first=True).double()
        mha.load_state_dict({"in_proj_weight": a.qkv.weight, "in_proj_bias": a.qkv.bias,
                             "out_proj.weight": a.proj.weight, "out_proj.bias": a.proj.bias})
        x = self.x
        causal = torch.triu(torch.ones(self.T, self.T, dtype=torch.bool), diagonal=1)
        pad = torch.zeros(self.B, self.T, dtype=torch.bool)
        pad[0, 3:] = pad[2, 1] = True
        additive = torch.randn(self.T, self.T, generator=self.gen, dtype=torch.float64)
        for kw in ({}, dict(attn_mask=causal), dict(key_padding_mask=pad), dict(attn_mask=additive),
                   dict(attn_mask=causal, key_padding_mask=pad)):
            want = mha(x, x, x, need_weights=False, **kw)[0]
            torch.testing.assert_close(a(x, **kw), want, rtol=1e-12, atol=1e-12, msg=str(list(kw)))

    @torch.no_grad()
    def test_padded_condition_tokens_are_ignored(self):
        """A padded condition token changes nothing: the same as calling without it."""
        cross = self.module(vdt_torch.CrossDiTBlock(self.D, 4))
        x, c, cond = self.x, self.c, self.cond
        keep = [self.NC, 4, 6]  # item b attends to its first keep[b] tokens
        pad = torch.arange(self.NC)[None, :] >= torch.tensor(keep)[:, None]
        self.check(cross(x, c, cond, cond_padding_mask=pad), lambda b: cross(x[b], c[b], cond[b, :keep[b]]))
        shared = pad[1:2]  # [1, Nc] with shared tokens
        self.check(cross(x, c, cond[:1], cond_padding_mask=shared), lambda b: cross(x[b], c[b], cond[0, :4]))
        causal = torch.triu(torch.ones(self.T, self.T, dtype=torch.bool), diagonal=1)
        y = cross(x, c, cond, self_mask=causal)
        self.check(y, lambda b: cross(x[b], c[b], cond[b], self_mask=causal))
        # A causal self-attention: the first tokens do not see the last one.
        x2 = x.clone()
        x2[:, -1] += torch.randn(self.D, generator=self.gen, dtype=torch.float64)  # (a constant would be normed away)
        y2 = cross(x2, c, cond, self_mask=causal)
        torch.testing.assert_close(y2[:, :-1], y[:, :-1], rtol=1e-12, atol=1e-12)
        self.assertGreater(float((y2[:, -1] - y[:, -1]).abs().max()), 1e-3)

    @torch.no_grad()
    def test_dit(self):
        m = random_dit()
        g = torch.Generator().manual_seed(3)
        x = torch.randn(self.B, 6, 2, generator=g, dtype=torch.float64)
        t = torch.tensor([3.0, 250.5, 999.0], dtype=torch.float64)
        cond = torch.randn(self.B, 10, 64, generator=g, dtype=torch.float64)
        self.check(m(x, t, cond), lambda b: m(x[b:b + 1], t[b:b + 1], cond[b:b + 1])[0])
        self.check(m(x, t, cond[:1]), lambda b: m(x[b:b + 1], t[b:b + 1], cond[:1])[0])
        self.check(m(x[:, :4], t, cond), lambda b: m(x[b:b + 1, :4], t[b:b + 1], cond[b:b + 1])[0])  # fewer tokens
        s = random_dit(cross=False)
        self.check(s(x, t), lambda b: s(x[b:b + 1], t[b:b + 1])[0])

    @torch.no_grad()
    def test_dit_is_its_parts(self):
        m = random_dit()
        x = torch.randn(2, 6, 2, dtype=torch.float64)
        t = torch.tensor([1.0, 500.0], dtype=torch.float64)
        cond = torch.randn(2, 10, 64, dtype=torch.float64)
        h = x @ m.x_embedder.weight.T + m.x_embedder.bias + m.pos_embed
        c = m.t_embedder(t)
        for blk in m.blocks:
            h = blk(h, c, cond)
        torch.testing.assert_close(m(x, t, cond), m.final_layer(h, c), rtol=1e-13, atol=1e-13)
        with self.assertRaisesRegex(ValueError, "need cond"):
            m(x, t)
        with self.assertRaisesRegex(ValueError, "7 tokens > the 6"):
            m(torch.zeros(2, 7, 2, dtype=torch.float64), t, cond)

    def test_dit_initialisation(self):
        m = vdt_torch.DiT(**CONFIG)
        np.testing.assert_allclose(m.pos_embed[0].numpy(), vdt_torch.sincos_1d(64, np.arange(6)).astype(np.float32))
        self.assertFalse(m.pos_embed.requires_grad)
        with torch.no_grad():  # adaLN-Zero: the final linear is zero
            y = m(torch.randn(2, 6, 2), torch.tensor([1.0, 2.0]), torch.randn(2, 10, 64))
        self.assertEqual(float(y.abs().max()), 0.0)

    def test_timestep_embedding(self):
        t = np.array([0.0, 1.0, 17.0, 999.0])
        for dim, flip, shift in ((256, True, 0.0), (128, False, 1.0), (7, True, 0.0)):
            half = dim // 2
            freq = np.exp(-math.log(10000) * np.arange(half) / (half - shift))
            s, c = np.sin(t[:, None] * freq), np.cos(t[:, None] * freq)
            expect = np.concatenate([c, s] if flip else [s, c], axis=1)
            if dim % 2:
                expect = np.concatenate([expect, np.zeros((len(t), 1))], axis=1)
            got = vdt_torch.timestep_embedding(torch.from_numpy(t), dim, flip, shift).numpy()
            np.testing.assert_allclose(got, expect, rtol=0, atol=1e-12)


class Export(unittest.TestCase):
    def setUp(self):
        self.dir = tempfile.TemporaryDirectory()

    def tearDown(self):
        self.dir.cleanup()

    def path(self, name):
        return os.path.join(self.dir.name, name)

    def test_plain_round_trip(self):
        m = random_dit()
        export.save_state_dict(self.path("a.safetensors"), m.state_dict())
        tensors, meta = vdt_io.load_file(self.path("a.safetensors"))
        self.assertEqual(meta, {"vdt.layout": "torch"})
        sd = m.state_dict()
        self.assertEqual(sorted(tensors), sorted(sd))
        for k, v in sd.items():
            self.assertEqual(tensors[k].dtype, np.float64)
            np.testing.assert_array_equal(tensors[k], v.numpy(), err_msg=k)
        back = vdt_torch.DiT(**CONFIG).double()
        back.load_state_dict({k: torch.from_numpy(v.copy()) for k, v in tensors.items()}, strict=True)
        x, t, cond = torch.randn(2, 6, 2, dtype=torch.float64), torch.tensor([4.0, 9.0]).double(), \
            torch.randn(2, 10, 64, dtype=torch.float64)
        with torch.no_grad():
            torch.testing.assert_close(back(x, t, cond), m(x, t, cond), rtol=0, atol=0)

    def test_packed_file(self):
        m = random_dit().float()
        names = export.save_state_dict(self.path("p.safetensors"), m.state_dict(), 16, m, prefix="m.")
        tensors, meta = vdt_io.load_file(self.path("p.safetensors"))
        self.assertEqual(meta, {"vdt.layout": "packed", "vdt.panel_width": "16"})
        self.assertEqual(names, sorted("m." + n for n in DIT_NAMES if n.endswith("weight")))  # 19 of 39
        for k, v in m.state_dict().items():
            got = tensors["m." + k]
            self.assertEqual((got.shape, got.dtype), (tuple(v.shape), np.float32), k)
            blocks = 3 if k.endswith("qkv.weight") or k.endswith("in_proj_weight") else 1
            if "m." + k in names:
                np.testing.assert_array_equal(export.unpack_blocks(got, 16, blocks), v.numpy(), err_msg=k)
                if blocks == 1:
                    np.testing.assert_array_equal(got.reshape(-1), packed_by_formula(v.numpy(), 16), err_msg=k)
            else:
                np.testing.assert_array_equal(got, v.numpy(), err_msg=k)
        with self.assertRaisesRegex(ValueError, "torch-layout"):
            export.load_checkpoint(self.path("p.safetensors"))
        # Read back into torch: the packed file holds the same model.
        back = vdt_torch.DiT(**CONFIG)
        back.load_state_dict(export.load_state_dict(self.path("p.safetensors"), back, prefix="m."), strict=True)
        for k, v in m.state_dict().items():
            torch.testing.assert_close(back.state_dict()[k], v, rtol=0, atol=0, msg=k)
        by_name = export.load_state_dict(self.path("p.safetensors"), prefix="m.")  # no module: the name rule
        self.assertTrue(all(torch.equal(by_name[k], v) for k, v in m.state_dict().items()))

    def test_cli(self):
        cfg = ["--in-channels", "2", "--tokens", "6", "--hidden", "64", "--heads", "4", "--depth", "2",
               "--mlp-hidden", "256", "--out-channels", "2"]
        self.assertEqual(export.main(["random-dit", self.path("r.safetensors"), *cfg, "--seed", "7",
                                      "--example", self.path("ex.safetensors")]), 0)
        weights, _ = vdt_io.load_file(self.path("r.safetensors"))
        self.assertEqual(sorted(weights), sorted(DIT_NAMES))
        ref = export.random_dit(dict(CONFIG), seed=7)
        for k, v in ref.state_dict().items():
            np.testing.assert_array_equal(weights[k], v.numpy(), err_msg=k)
        ex, _ = vdt_io.load_file(self.path("ex.safetensors"))
        with torch.no_grad():
            y = ref(*(torch.from_numpy(ex[k].copy()) for k in ("x", "t", "context")))
        np.testing.assert_array_equal(ex["y"], y.numpy())
        # A torch checkpoint as DiT's training script saves it, through the export path.
        torch.save({"model": {"module." + k: v for k, v in ref.state_dict().items()}, "args": None},
                   self.path("ckpt.pt"))
        self.assertEqual(export.main(["export", self.path("ckpt.pt"), self.path("p8.safetensors"), "--key", "model",
                                      "--strip-prefix", "module.", "--panel-width", "8", "--dtype", "f64"]), 0)
        packed, meta = vdt_io.load_file(self.path("p8.safetensors"))
        self.assertEqual(meta["vdt.panel_width"], "8")
        w = ref.state_dict()["blocks.1.cross_attn.in_proj_weight"].double().numpy()
        np.testing.assert_array_equal(packed["blocks.1.cross_attn.in_proj_weight"], export.pack_blocks(w, 8, 3))
        self.assertEqual(packed["pos_embed"].dtype, np.float64)
        # A wrong name in a DiT checkpoint is refused before anything is written.
        bad = dict(ref.state_dict())
        bad["blocks.0.mlp.fc3.weight"] = bad.pop("blocks.0.mlp.fc2.weight")
        torch.save(bad, self.path("bad.pt"))
        with self.assertRaisesRegex(RuntimeError, "fc3"):
            export.main(["export", self.path("bad.pt"), self.path("bad.safetensors")])
        self.assertFalse(os.path.exists(self.path("bad.safetensors")))
        self.assertEqual(export.cli(["export", self.path("bad.pt"), self.path("bad.safetensors")]), 1)
        self.assertEqual(export.cli(["export", self.path("p8.safetensors"), self.path("again.safetensors")]), 1)
        self.assertFalse(os.path.exists(self.path("again.safetensors")))

    def test_batchnorm_counter_is_left_out(self):
        m = nn.Sequential(nn.Conv2d(2, 4, 3), nn.BatchNorm2d(4))
        self.assertIn("1.num_batches_tracked", m.state_dict())
        export.save_state_dict(self.path("bn.safetensors"), m.state_dict(), 8, m)
        tensors, _ = vdt_io.load_file(self.path("bn.safetensors"))
        self.assertEqual(sorted(tensors), ["0.bias", "0.weight", "1.bias", "1.running_mean", "1.running_var",
                                           "1.weight"])
        np.testing.assert_array_equal(tensors["0.weight"], m.state_dict()["0.weight"].numpy())  # convs not packed

    def test_dtypes(self):
        sd = {"a.weight": torch.ones(4, 2, dtype=torch.bfloat16) * 1.5, "b": torch.arange(3), "c": torch.ones(2).half()}
        got = export.to_numpy(sd)
        self.assertEqual((got["a.weight"].dtype, got["b"].dtype, got["c"].dtype), (np.float32, np.int64, np.float16))
        np.testing.assert_array_equal(got["a.weight"], np.full((4, 2), 1.5, np.float32))
        self.assertEqual(export.to_numpy(sd, np.float64)["b"].dtype, np.int64)  # only floats convert

    def test_config_inference(self):
        shapes = {k: tuple(v.shape) for k, v in vdt_torch.DiT(**CONFIG, cross_attention=False).state_dict().items()}
        self.assertEqual(export.dit_config_of(shapes), dict(CONFIG, heads=1, frequency_embedding_size=256,
                                                           cross_attention=False))
        self.assertIsNone(export.dit_config_of({"weight": (4, 4)}))


# ---- the planner policy (vdt_torch.planner; issue 16) ---------------------------------------------

TINY = dict(waypoints=6, hidden=16, heads=2, depth=2, mlp_hidden=32, frequency_embedding_size=16, bev_channels=4,
            bev_nx=6, bev_ny=6, bev_token_h=3, bev_token_w=3, max_detections=4, context_tokens=2, steps=4)
ANSWER = {"detections": [{"class": "car", "x": 12.5, "y": -3.25, "heading": 0.125, "size": [4.5, 1.875]},
                         {"class": "bus", "x": 30.0, "y": 1.5}],
          "advice": {"speed": "keep", "direction": "straight"}}
PROPOSAL = [[2.0, 0.0], [4.1, 0.1], [6.3, 0.25], [8.4, 0.5], [10.5, 0.8], [12.5, 1.2]]


def planner_names(tse, caf, cap, bfc, context="structured", depth=2):
    """The C++ visit list of contract section 1, written out (not read from the module)."""
    names = ["bev.proj.weight", "bev.proj.bias", "bev_pos_embed", "path_mean", "path_std",
             "denoiser.x_embedder.weight", "denoiser.x_embedder.bias", "denoiser.pos_embed",
             "denoiser.final_layer.linear.weight", "denoiser.final_layer.linear.bias",
             "denoiser.final_layer.adaLN_modulation.1.weight", "denoiser.final_layer.adaLN_modulation.1.bias"]
    if context == "structured":
        names += ["context.speed_embedding.weight", "context.direction_embedding.weight",
                  "context.class_embedding.weight", "context.detection_proj.weight", "context.detection_proj.bias"]
    else:
        names += ["context.proj.weight", "context.proj.bias"]
    if tse:
        names += [f"denoiser.t_embedder.mlp.{i}.{w}" for i in (0, 2) for w in ("weight", "bias")]
    if not caf:
        names += ["cond_proj.weight", "cond_proj.bias"]
    for i in range(depth):
        names += [f"denoiser.blocks.{i}.{n}" for n in BLOCK_NAMES if caf or ".cross_attn." not in "." + n]
    return sorted(names)


def tiny_policy(seed=3, dtype=torch.float64, **switches):
    from vdt_torch import planner
    cfg = planner.PlannerConfig(**dict(TINY, **switches), scalar=str(dtype).split(".")[1])
    return planner.random_policy(cfg, seed=seed, std=0.2)


class PlannerNames(unittest.TestCase):
    def test_every_switch_combination(self):
        for tse in (0, 1):
            for caf in (0, 1):
                for cap in (0, 1):
                    for bfc in (0, 1):
                        p = tiny_policy(tse=bool(tse), caf=bool(caf), cap=bool(cap), bfc=bool(bfc))
                        sd = p.state_dict()
                        self.assertEqual(sorted(sd), planner_names(tse, caf, cap, bfc), (tse, caf, cap, bfc))
                        tokens = 9 if bfc else 36
                        self.assertEqual(tuple(sd["bev_pos_embed"].shape), (1, tokens, 16))
                        self.assertEqual(tuple(sd["bev.proj.weight"].shape), (16, 4))
                        self.assertEqual(tuple(sd["denoiser.pos_embed"].shape), (1, 6, 16))
                        ada = sd["denoiser.blocks.0.adaLN_modulation.1.weight"]
                        self.assertEqual(tuple(ada.shape), ((9 if caf else 6) * 16, 16))
                        if not caf:
                            self.assertEqual(tuple(sd["cond_proj.weight"].shape), (16, 32))
        ext = tiny_policy(context="external", context_in_dim=8)
        self.assertEqual(sorted(ext.state_dict()), planner_names(1, 1, 1, 1, "external"))
        self.assertEqual(tuple(ext.state_dict()["context.proj.weight"].shape), (16, 8))

    def test_fixed_buffers(self):
        from vdt_torch import planner
        p = planner.Policy(planner.PlannerConfig(**TINY))
        self.assertFalse(p.bev_pos_embed.requires_grad)
        self.assertFalse(p.denoiser.pos_embed.requires_grad)
        np.testing.assert_array_equal(p.bev_pos_embed[0].numpy(),
                                      vdt_torch.sincos_2d(16, 3).astype(np.float32))  # square grid: DiT's table
        self.assertEqual(sorted(n for n, _ in p.named_buffers()), ["path_mean", "path_std"])

    def test_config_is_the_cpp_default(self):
        """PlannerConfig's defaults are include/vdt/planner/config.hpp's DefaultConfig."""
        from vdt_torch import planner
        header = os.path.join(os.path.dirname(__file__), "..", "..", "include", "vdt", "planner", "config.hpp")
        if not os.path.exists(header):
            self.skipTest("no include/vdt/planner/config.hpp")
        import re
        with open(header) as f:
            text = f.read()
        body = text[text.index("struct DefaultConfig"):]
        body = body[:body.index("};")]
        found = {}
        for decl in re.findall(r"static constexpr [\w:]+ ([^;]+);", body):
            for part in decl.split(","):
                name, value = (x.strip() for x in part.split("="))
                found[name] = value.split("::")[-1]
        default = planner.PlannerConfig()
        self.assertGreater(len(found), 20)
        for name, value in found.items():
            got = getattr(default, name)
            want = {"true": True, "false": False}.get(value, value)
            if isinstance(got, bool) or isinstance(want, bool):
                self.assertEqual(got, want, name)
            elif isinstance(got, int):
                self.assertEqual(got, int(want), name)
            else:
                self.assertEqual(got, want, name)
        self.assertIn("using scalar = float;", body)
        self.assertEqual(default.scalar, "float32")


class PlannerPlans(unittest.TestCase):
    def setUp(self):
        g = torch.Generator().manual_seed(7)
        self.grid = torch.randn(4, 6, 6, generator=g, dtype=torch.float64)
        self.noise = torch.randn(4, 6, 2, generator=g, dtype=torch.float64)
        self.prop = torch.tensor(PROPOSAL, dtype=torch.float64)

    def plan(self, p, **kw):
        return p.plan(self.prop, bev_grid=self.grid, context=ANSWER, **kw)

    def test_batched_plan_is_single_plans(self):
        for switches in (dict(), dict(caf=False), dict(tse=False, cap=False), dict(scheduler="ddim", steps=20),
                         dict(path="absolute", bfc=False)):
            p = tiny_policy(**switches)
            batch = self.plan(p, noise=self.noise, trajectory=True)
            self.assertEqual(tuple(batch["waypoints"].shape), (4, 6, 2))
            self.assertGreater(float((batch["waypoints"][1] - batch["waypoints"][0]).abs().max()), 1e-3)
            for k in range(4):
                one = self.plan(p, noise=self.noise[k:k + 1], trajectory=True)
                # Rows of one GEMM against a GEMM of other rows: equal to float64 rounding.
                torch.testing.assert_close(one["waypoints"][0], batch["waypoints"][k], rtol=0, atol=1e-12,
                                           msg=str(switches))
                torch.testing.assert_close(one["trajectory"][:, 0], batch["trajectory"][:, k], rtol=0, atol=1e-12)

    def test_float32_follows_float64(self):
        for switches in (dict(), dict(caf=False, tse=False), dict(scheduler="ddim", steps=20)):
            p64 = tiny_policy(**switches)
            p32 = tiny_policy(dtype=torch.float32, **switches)
            for k, v in p64.state_dict().items():
                np.testing.assert_array_equal(p32.state_dict()[k].numpy(), v.float().numpy(), err_msg=k)
            a, b = self.plan(p64)["waypoints"], self.plan(p32)["waypoints"]
            self.assertEqual(b.dtype, torch.float32)
            # The float tolerance on waypoints (a few metres, 4 steps of 2 blocks).
            np.testing.assert_allclose(b.numpy(), a.numpy(), rtol=0, atol=1e-4, err_msg=str(switches))

    def test_trajectory_and_schedule(self):
        p = tiny_policy()
        out = self.plan(p, trajectory=True)
        s = out["schedule"]
        self.assertEqual(s.timesteps, [144, 108, 72, 36])  # t_start 144: ve_sigma 0.4994 <= 0.5 < 0.5032
        self.assertEqual(out["trajectory"].shape, (5, 6, 2))
        np.testing.assert_allclose(out["trajectory"][0].numpy(), self.prop.numpy(), rtol=0, atol=1e-12)
        torch.testing.assert_close(out["trajectory"][-1], out["waypoints"], rtol=0, atol=0)  # sigma 0: x = x0
        d = tiny_policy(scheduler="ddim", steps=20).schedule()
        self.assertEqual((d.timesteps, d.first_step), ([100, 50, 0], 17))
        from vdt_torch import planner
        r = p.schedule(planner.PolicyOptions(sigma_start=0.5, renoise_sigma=0.5), renoised=True)
        self.assertEqual(r.timesteps, [196, 147, 98, 49])

    def test_bev_tokens_input_and_switches_matter(self):
        p = tiny_policy()
        out = self.plan(p)
        again = p.plan(self.prop, bev_tokens=out["bev_tokens"], context=ANSWER)
        torch.testing.assert_close(again["waypoints"], out["waypoints"], rtol=0, atol=0)
        other = dict(ANSWER, advice={"speed": "stop", "direction": "left"})
        moved = p.plan(self.prop, bev_grid=self.grid, context=other)["waypoints"]
        self.assertGreater(float((moved - out["waypoints"]).abs().max()), 1e-3)  # the context is used
        moved = p.plan(self.prop, bev_grid=self.grid * 2, context=ANSWER)["waypoints"]
        self.assertGreater(float((moved - out["waypoints"]).abs().max()), 1e-3)  # so is the BEV grid
        with self.assertRaisesRegex(ValueError, "exactly one"):
            p.plan(self.prop, context=ANSWER)

    def test_schedulers_are_the_references(self):
        """ei_step (the C++ order) is k-diffusion's sample_dpmpp_2m loop, and ddim_step_sample is
        gen_diffusion_reference's Ddim.step (sample prediction, no clipping), bit for bit."""
        sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        import gen_diffusion_reference as ref
        import kdiffusion_ref  # k-diffusion's loop, outside the mirror
        from vdt_torch import schedulers
        acp = schedulers.train_alphas_cumprod()
        torch.testing.assert_close(acp, torch.cumprod(1.0 - ref.make_betas(dict(ref.BETA_DEFAULTS)), dim=0),
                                   rtol=0, atol=0)
        model = lambda x, s: x / (1 + s * s) + 0.25 * s / (1 + s)  # noqa: E731
        for dtype in (torch.float32, torch.float64):
            sched = schedulers.ei_schedule(acp, 0.8, 6, dtype)
            x0 = self.noise.to(dtype)
            for order in (1, 2):
                want = kdiffusion_ref.sample_dpmpp_2m(model, x0.clone(), sched.sigmas, order)
                x, prev = x0.clone(), None
                for i in range(sched.steps):
                    d = model(x, sched.sigmas[i])
                    x, prev = schedulers.ei_step(x, d, sched.sigmas, i, prev, order), d
                torch.testing.assert_close(x, want, rtol=0, atol=0)
            cfg = dict(ref.DDIM_DEFAULTS, prediction_type="sample", clip_sample=False)
            ddim = ref.Ddim(cfg, dtype)
            ddim.set_timesteps(20)
            s = schedulers.ddim_schedule(acp, 1.0, 20, dtype)
            x = x0.clone()
            for t in s.timesteps:
                out = x * 0.5 + 0.1
                want, _ = ddim.step(out, t, x)
                x = schedulers.ddim_step_sample(x, out, s.alpha(t, dtype), s.alpha(s.prev(t), dtype))
                torch.testing.assert_close(x, want, rtol=0, atol=0)

    def test_eq2_loss_trains_the_denoiser(self):
        """A training step's loss (helper E's losses.eq2_loss, Eq. 2) reaches every denoiser weight."""
        try:
            from vdt_torch import losses
        except ImportError:
            self.skipTest("no vdt_torch.losses")
        p = tiny_policy().train()
        for prm in p.parameters():
            prm.requires_grad_(True)
        p.bev_pos_embed.requires_grad_(False)
        p.denoiser.pos_embed.requires_grad_(False)
        cond, c_cond = p.condition(p.encode_bev(self.grid), p.encode_context(ANSWER))
        from vdt_torch import planner
        gt = p.normalise(planner.to_repr(self.prop + 0.5, "deltas"))[None]  # a target in the state's units
        z = p.normalise(planner.to_repr(self.prop, "deltas"))[None] + 0.5 * self.noise[:1]
        x0 = p.denoise(z / (1 + 0.25) ** 0.5, torch.tensor(144.0, dtype=torch.float64), cond, c_cond)
        loss = losses.eq2_loss(x0, gt)
        loss.backward()
        self.assertGreater(float(loss), 0)
        for name, prm in p.named_parameters():
            if prm.requires_grad and name.startswith(("denoiser.", "bev.proj", "context.detection_proj")):
                self.assertIsNotNone(prm.grad, name)
                self.assertGreater(float(prm.grad.abs().max()), 0, name)


class PlannerExport(unittest.TestCase):
    def setUp(self):
        self.dir = tempfile.TemporaryDirectory()

    def tearDown(self):
        self.dir.cleanup()

    def path(self, name):
        return os.path.join(self.dir.name, name)

    def test_random_policy_cli(self):
        import json
        from vdt_torch import planner
        cfg = dict(TINY, caf=False)
        self.assertEqual(export.main(["random-policy", "--out", self.path("p.safetensors"), "--config", json.dumps(cfg),
                                      "--seed", "5"]), 0)
        tensors, meta = vdt_io.load_file(self.path("p.safetensors"))
        self.assertEqual(meta["vdt.layout"], "torch")
        self.assertEqual(json.loads(meta["vdt.planner.config"]), json.loads(planner.PlannerConfig(**cfg).to_json()))
        self.assertEqual(sorted(tensors), planner_names(1, 0, 1, 1))
        ref = planner.random_policy(planner.PlannerConfig(**cfg), seed=5, std=0.1)
        for k, v in ref.state_dict().items():
            np.testing.assert_array_equal(tensors[k], v.numpy(), err_msg=k)
        back = export.load_policy(self.path("p.safetensors"))
        self.assertEqual(back.config, ref.config)
        # Packed, then read back through the module's packed names: the same policy.
        self.assertEqual(export.main(["random-policy", "--out", self.path("q.safetensors"), "--config", json.dumps(cfg),
                                      "--seed", "5", "--panel-width", "8", "--prefix", "m."]), 0)
        packed = export.load_policy(self.path("q.safetensors"), prefix="m.")
        for k, v in ref.state_dict().items():
            torch.testing.assert_close(packed.state_dict()[k], v, rtol=0, atol=0, msg=k)
        import contextlib
        import io
        printed = io.StringIO()
        with contextlib.redirect_stdout(printed):
            self.assertEqual(export.main(["policy-names", "--config", json.dumps(cfg)]), 0)
        lines = printed.getvalue().split("\n")[:-1]
        self.assertEqual(sorted(line.split()[0] for line in lines), planner_names(1, 0, 1, 1))
        self.assertIn("cond_proj.weight 16x32", lines)
        self.assertEqual(export.cli(["random-policy", "--out", self.path("r.safetensors"), "--config",
                                     '{"hiden": 16}']), 1)
        self.assertFalse(os.path.exists(self.path("r.safetensors")))

    def test_torchscript(self):
        from vdt_torch import planner
        for switches in (dict(), dict(caf=False, tse=False, scheduler="ddim", steps=20)):
            p = tiny_policy(dtype=torch.float32, **switches)
            ins = planner.example_inputs(p, seed=2)
            frozen, err = planner.export_torchscript(p, self.path("p.pt"), ins)
            self.assertLessEqual(err, 1e-6)
            loaded = torch.jit.load(self.path("p.pt"))
            with torch.no_grad():
                want = planner.eager_plan(p, *ins)
                torch.testing.assert_close(loaded(*ins), want, rtol=0, atol=1e-6)
                # Other inputs than the traced ones: the graph is not specialised to its example.
                for count in (1, 5):  # and other context counts (CAP's windows, the cond length)
                    other = planner.example_inputs(p, seed=9, context_count=count)
                    torch.testing.assert_close(loaded(*other), planner.eager_plan(p, *other), rtol=0, atol=1e-6)
            # eager_plan is Policy.plan from tokens.
            ctx = p.encode_context(ANSWER).detach()
            prop = torch.tensor(PROPOSAL)
            grid = torch.randn(4, 6, 6)
            with torch.no_grad():
                tokens = p.encode_bev(grid)
            torch.testing.assert_close(planner.eager_plan(p, tokens, ctx, prop),
                                       p.plan(prop, bev_grid=grid, context=ANSWER)["waypoints"], rtol=0, atol=0)
        small = ('{"hidden": 16, "heads": 2, "depth": 1, "mlp_hidden": 32, "bev_nx": 6, "bev_ny": 6, '
                 '"bev_token_h": 3, "bev_token_w": 3, "steps": 3}')
        self.assertEqual(export.main(["torchscript", "--out", self.path("cli.pt"), "--config", small,
                                      "--example", self.path("ex.safetensors")]), 0)
        ex, _ = vdt_io.load_file(self.path("ex.safetensors"))
        self.assertEqual(sorted(ex), ["bev_tokens", "ctx_tokens", "proposal", "waypoints"])
        with torch.no_grad():
            y = torch.jit.load(self.path("cli.pt"))(*(torch.from_numpy(ex[k].copy())
                                                       for k in ("bev_tokens", "ctx_tokens", "proposal")))
        np.testing.assert_array_equal(y.numpy(), ex["waypoints"])


class ReferenceFiles(unittest.TestCase):
    """gen_nn_reference's packed copies hold the plain files' weights in the panel layout
    (run with --reference DIR, the generator's output directory)."""
    WIDTHS = {"f32": (8, 16, 32), "f64": (4, 8, 16)}
    NOT_LINEAR = {"embedding": ["m.weight"]}  # an nn.Embedding table, 2-D but not packed

    def test_packed_copies(self):
        d = os.environ.get("VDT_NN_REFERENCE_DIR")
        if not d:
            self.skipTest("needs --reference DIR")
        plain = sorted(f for f in os.listdir(d) if f.endswith(".safetensors") and ".packed" not in f)
        checked = 0
        for f in plain:
            case, tag, _ = f.rsplit(".", 2)
            tensors, _ = vdt_io.load_file(os.path.join(d, f))
            weights = {k: v for k, v in tensors.items() if k.startswith("m.")}
            if not weights:
                continue
            expect = export.packed_weights_by_name({k: v.shape for k, v in weights.items()},
                                                   self.NOT_LINEAR.get(case, ()))
            for nr in self.WIDTHS[tag]:
                packed, meta = vdt_io.load_file(os.path.join(d, f"{case}.packed{nr}.{tag}.safetensors"))
                self.assertEqual(meta, {"vdt.layout": "packed", "vdt.panel_width": str(nr)}, f)
                self.assertEqual(sorted(packed), sorted(weights), f)
                for k, v in weights.items():
                    self.assertEqual((packed[k].shape, packed[k].dtype), (v.shape, v.dtype), k)
                    want = export.pack_blocks(v, nr, expect[k]) if k in expect else v
                    np.testing.assert_array_equal(packed[k], want, err_msg=f"{case} NR {nr} {k}")
                checked += 1
        self.assertGreater(checked, 60)


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--reference":
        os.environ["VDT_NN_REFERENCE_DIR"] = sys.argv[2]
        del sys.argv[1:3]
    unittest.main(verbosity=2)
