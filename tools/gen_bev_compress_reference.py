#!/usr/bin/python3
"""Parity data for vdt/bev/compress.hpp and vdt/bev/depth_net.hpp: torch 1.13 modules with random
weights, their inputs and outputs.

usage: gen_bev_compress_reference.py OUT_DIR

Writes OUT_DIR/<case>.<f32|f64>.safetensors for each case, computed by torch in that dtype on one
thread: the module's state_dict under "m." (without BatchNorm's num_batches_tracked), the input
and the outputs.
  pool_linear  BEV feature compression, the cheap default: AdaptiveAvgPool2d((10, 10)) of a
               (C, X, Y) = (16, 47, 53) grid (neither extent divisible by 10, so the floor/ceil
               windows overlap), flatten(2).transpose(1, 2), Linear(16, 32). Input "grid",
               output "tokens" (100, 32).
  conv_stack   the learned alternative: three stages Conv2d(k 3, stride 2, padding 1, no bias) ->
               BatchNorm2d (eval, non-trivial running statistics) -> ReLU, 16 -> 16 -> 32 -> 24
               channels on a (16, 40, 36) grid (-> 20x18 -> 10x9 -> 5x5), then the 25 cells as
               tokens through Linear(24, 32). Also "stage<i>": each stage's output.
  depth_net    LSS CamEncode's head (nv-tlabs/lift-splat-shoot src/models.py, CamEncode.depthnet
               and get_depth_dist): a 1x1 Conv2d(512, D + C) on N = 2 backbone maps (512, 8, 22),
               softmax over the first D = 41 channels, the next C = 64 the context features.
               Input "x" (N, 512, 8, 22), outputs "depth" (N, D, 8, 22) and "features" (N, C, 8, 22).
"""
import os
import sys

import torch
from torch import nn

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import vdt_io  # noqa: E402
from vdt_torch.bev import ConvBfc, PoolBfc  # noqa: E402,F401  (the BFC modules of the mirror)

torch.set_num_threads(1)


class DepthNet(nn.Module):
    def __init__(self, cin, depth_bins, channels):
        super().__init__()
        self.D, self.C = depth_bins, channels
        self.depthnet = nn.Conv2d(cin, depth_bins + channels, kernel_size=1, padding=0)

    def forward(self, x):
        x = self.depthnet(x)
        return dict(depth=x[:, :self.D].softmax(dim=1), features=x[:, self.D:(self.D + self.C)])


def randomise(module, gen):
    for name, p in module.named_parameters():
        p.data = torch.randn(p.shape, generator=gen, dtype=torch.float64) * (0.3 if name.endswith("weight") else 0.5)
    for name, m in module.named_modules():
        if isinstance(m, nn.BatchNorm2d):  # eval-mode statistics far from (0, 1)
            m.weight.data = 0.5 + torch.rand(m.weight.shape, generator=gen, dtype=torch.float64)
            m.running_mean = torch.randn(m.running_mean.shape, generator=gen, dtype=torch.float64)
            m.running_var = 0.2 + 2 * torch.rand(m.running_var.shape, generator=gen, dtype=torch.float64)


def cases(gen):
    yield "pool_linear", PoolBfc(16, (10, 10), 32), torch.randn(16, 47, 53, generator=gen, dtype=torch.float64), "grid"
    yield "conv_stack", ConvBfc(16, (16, 32, 24), 32), torch.randn(16, 40, 36, generator=gen, dtype=torch.float64), \
        "grid"
    yield "depth_net", DepthNet(512, 41, 64), torch.randn(2, 512, 8, 22, generator=gen, dtype=torch.float64), "x"


def main(out):
    os.makedirs(out, exist_ok=True)
    gen = torch.Generator().manual_seed(1313)
    count = 0
    for name, module, x, input_name in cases(gen):
        randomise(module, gen)
        for dtype, tag in ((torch.float32, "f32"), (torch.float64, "f64")):
            m = module.to(dtype).eval()
            with torch.no_grad():
                y = m(x.to(dtype))
            outputs = y if isinstance(y, dict) else dict(tokens=y)
            tensors = {"m." + k: v.detach().numpy().copy() for k, v in m.state_dict().items()
                       if not k.endswith("num_batches_tracked")}
            tensors[input_name] = x.to(dtype).numpy()
            tensors.update({k: v.detach().contiguous().numpy() for k, v in outputs.items()})
            vdt_io.save_file(os.path.join(out, f"{name}.{tag}.safetensors"), tensors)
            count += 1
    print(f"{count} bev compression reference files in {out}")
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    sys.exit(main(sys.argv[1]))
