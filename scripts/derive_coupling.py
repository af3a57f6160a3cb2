#!/usr/bin/env python3
"""Derive the VS network coupling matrix W from the compartment model in sensor_core.network and
write it to resources/coupling.json (model parameters included, so the file documents itself).

    python scripts/derive_coupling.py [--g-gap 2.0] [--g-inh 0.5] [-o resources/coupling.json]
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from sensor_core.network import chain_coupling

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "resources" / "coupling.json"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--g-gap", type=float, default=2.0, help="gap-junction conductance / leak (default 2.0)")
    ap.add_argument("--g-inh", type=float, default=0.5, help="VS1-VS10 inhibition / leak (default 0.5)")
    ap.add_argument("-o", "--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    try:
        w = chain_coupling(args.g_gap, args.g_inh)
    except ValueError as exc:
        print(f"derive_coupling: {exc}", file=sys.stderr)
        return 2
    doc = {
        "description": "VS network coupling W (axon = W d, d10 = VS10 + HSN); rows: axon terminal, "
                       "columns: dendritic input VS1..VS10",
        "model": {"kind": "chain of 10 axon compartments, gap junctions between neighbours, "
                          "graded inhibition VS1<->VS10, steady state; W = g_leak * inv(A)",
                  "g_leak": 1.0, "g_gap": args.g_gap, "g_inh": args.g_inh,
                  "generated_by": "scripts/derive_coupling.py"},
        "matrix": np.round(w, 6).tolist(),
    }
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
