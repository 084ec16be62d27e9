#!/usr/bin/python3
"""Export weights to safetensors for vdt, in torch's layout or pre-packed (vdt_torch.export).

  export_weights.py export CKPT OUT [--panel-width NR]     a checkpoint (.pt, .safetensors, .npz)
  export_weights.py random-dit OUT --in-channels ... [--panel-width NR] [--example PATH]
  export_weights.py names --in-channels ...                 a DiT config's state_dict names
  export_weights.py random-policy --out OUT [--config JSON]  a seeded random planner Policy
                                                            (metadata vdt.planner.config)
  export_weights.py policy-names [--config JSON]            a planner config's state_dict names
  export_weights.py torchscript --out OUT.pt [--weights W]   the frozen TorchScript plan of a
                                                            Policy (the benchmark's peer)

`export_weights.py <command> --help` for the options; tools/README.md for the layouts.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from vdt_torch import export  # noqa: E402

if __name__ == "__main__":
    sys.exit(export.cli())
