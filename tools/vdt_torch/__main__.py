"""python3 -m vdt_torch: the exporter's command line (tools/export_weights.py)."""
import sys

from .export import cli

sys.exit(cli())
