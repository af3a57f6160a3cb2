#!/usr/bin/env python3
"""Derive the VS network coupling matrix W from the compartment model in sensor_core.network and
write it to resources/coupling.json (model parameters included, so the file documents itself).

    python scripts/derive_coupling.py [--g-gap 0.5] [--g-inh 0.25] [-o resources/coupling.json]

The default strengths were chosen with the simulator (docs/accuracy-and-speed.md, "The coupling"): stronger gap junctions
help on fine, homogeneous textures and hurt on scenes whose contrast varies over tens of degrees
(a bright sky over textured ground, one dense sector), because the network then mixes the large,
texture-dependent responses of distal cells into the two cells that fix the crossing.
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
    ap.add_argument("--g-gap", type=float, default=0.5, help="gap-junction conductance / leak (default 0.5)")
    ap.add_argument("--g-inh", type=float, default=0.25, help="VS1-VS10 inhibition / leak (default 0.25)")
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
    rows = ",\n".join("  " + json.dumps(row) for row in doc.pop("matrix"))
    text = json.dumps(doc, indent=1)[:-2] + ',\n "matrix": [\n' + rows + "\n ]\n}\n"   # one row per line
    json.loads(text)
    args.out.write_text(text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
