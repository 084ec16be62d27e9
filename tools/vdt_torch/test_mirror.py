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
