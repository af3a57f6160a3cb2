"""Dendritic and axon-terminal receptive fields of VS1..VS10 (paper 4.2, Figs. 6 and 7).

A 5.7 deg bright square on a dark background sweeps the frontal hemisphere at 120 deg/s, up and
down along meridians and left and right along parallels. Each frame's response is filed under
the equisolid (equal-area) bin of the square's centre, 36 x 36 bins over the hemisphere. The
vertical component of a cell's field is half the difference of its mean responses to downward
and upward sweeps in a bin (VS cells: downward positive), the horizontal one likewise for
rightward minus leftward.

Figures of merit, computed from the maps:
- centre: azimuth of the centroid of a field's positive vertical lobe (dendrites: expected at the
  cell's column, phi_k);
- width: spread (weighted standard deviation) in azimuth of the positive lobe within 30 deg of
  the equator (axon fields are
  wider, through the network);
- matched filter: the correlation of the field with the flow field (downward component) of the
  rotation that drives the cell hardest, about the equatorial axis 90 deg to its left, and the
  equatorial axis whose flow correlates best. The paper notes that axon fields resemble rotations
  about axes along the equator.
"""

from __future__ import annotations

import math

import numpy as np

from .. import geometry
from .tasks import RF_SPEED_DPS, RF_SQUARE_DEG, Task

NAME = "receptive-fields"
WIDTH_BAND_DEG = 30.0          # the width is measured within +-30 deg of the equator
PAPER = {"bins": 36, "trials": 21, "square_deg": RF_SQUARE_DEG, "speed_dps": RF_SPEED_DPS}


def sweep(quick: bool) -> dict:
    if quick:
        return {"bins": 12, "lines": 8, "seeds": [0]}
    return {"bins": 36, "lines": 48, "seeds": [0, 1]}


def _lines(n: int) -> list[float]:
    return np.round(-90.0 + 180.0 * (np.arange(n) + 0.5) / n, 4).tolist()


def plan(quick: bool) -> list[Task]:
    s = sweep(quick)
    return [Task.make("rf_sweep", orientation=o, line=line, direction=d, seed=seed, bins=s["bins"])
            for o in ("v", "h") for line in _lines(s["lines"]) for d in (1, -1) for seed in s["seeds"]]


def bin_directions(bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit direction (bins, bins, 3) of each equisolid bin centre and whether it is inside the
    hemisphere."""
    c = (np.arange(bins) + 0.5) / bins * 2 - 1
    x, y = np.meshgrid(c, -c)                                 # row 0 at the top
    rho = np.hypot(x, y)
    inside = rho <= 1.0
    theta = 2 * np.arcsin(np.clip(rho, 0, 1) * math.sin(math.pi / 4))
    with np.errstate(invalid="ignore", divide="ignore"):
        ux = np.where(rho > 0, x / rho, 0.0)
        uy = np.where(rho > 0, y / rho, 0.0)
    d = np.stack([np.cos(theta), np.sin(theta) * ux, np.sin(theta) * uy], axis=-1)
    return d, inside


def rotation_template(axis_deg: float, bins: int) -> np.ndarray:
    """Downward image-motion component at each bin for a camera rotation about the equatorial axis
    at azimuth axis_deg (positive rate): (a x d) . e_el."""
    d, inside = bin_directions(bins)
    el = np.arcsin(np.clip(d[..., 2], -1, 1))
    az = np.arctan2(d[..., 1], d[..., 0])
    e_el = np.stack([-np.sin(el) * np.cos(az), -np.sin(el) * np.sin(az), np.cos(el)], axis=-1)
    flow = np.cross(geometry.axis_vector(axis_deg), d)
    return np.where(inside, np.sum(flow * e_el, axis=-1), np.nan)


def _maps(results: dict, s: dict) -> dict:
    bins = s["bins"]
    n_vals = geometry.N_CELLS + geometry.N_VS
    acc = {(o, d): [np.zeros(bins * bins), np.zeros((bins * bins, n_vals))] for o in "vh" for d in (1, -1)}
    for task, res in results.items():
        a = task.args
        cnt, tot = acc[(a["orientation"], a["direction"])]
        for key, n, dend, axon in res["cells"]:
            cnt[key] += n
            tot[key] += np.concatenate([dend, axon])
    mean = {}
    for k, (cnt, tot) in acc.items():
        with np.errstate(invalid="ignore", divide="ignore"):
            mean[k] = np.where(cnt[:, None] > 0, tot / cnt[:, None], np.nan)
    vertical = (mean[("v", -1)] - mean[("v", 1)]) / 2          # downward minus upward
    horizontal = (mean[("h", 1)] - mean[("h", -1)]) / 2        # rightward minus leftward
    shape = (bins, bins, n_vals)
    return {"vertical": vertical.reshape(shape), "horizontal": horizontal.reshape(shape)}


def _correlation(field: np.ndarray, template: np.ndarray, ok: np.ndarray) -> float:
    f = field[ok] - field[ok].mean()
    t = template[ok] - template[ok].mean()
    den = math.sqrt(float(f @ f) * float(t @ t))
    return float(f @ t) / den if den > 0 else 0.0


def _field_metrics(field: np.ndarray, bins: int, expected_axis: float, axes: np.ndarray,
                   templates: np.ndarray) -> dict:
    d, inside = bin_directions(bins)
    ok = inside & np.isfinite(field)
    pos = np.where(ok, np.maximum(field, 0), 0)
    if not np.any(pos > 0):
        return {"centre_az_deg": math.nan, "width_deg": math.nan, "template_r": math.nan,
                "matched_axis_deg": math.nan, "matched_r": math.nan}
    c = np.tensordot(pos, d, axes=([0, 1], [0, 1]))
    centre = float(np.degrees(np.arctan2(c[1], c[0])))
    az = np.degrees(np.arctan2(d[..., 1], d[..., 0]))
    band = pos * (np.abs(d[..., 2]) <= math.sin(math.radians(WIDTH_BAND_DEG)))   # azimuth is ill-defined near the poles
    width = float(np.sqrt(np.sum(band * (az - centre) ** 2) / np.sum(band))) if band.sum() > 0 else math.nan
    rs = [_correlation(field, t, ok) for t in templates]
    k = int(np.argmax(rs))
    return {"centre_az_deg": centre, "width_deg": width,
            "template_r": _correlation(field, rotation_template(expected_axis, bins), ok),
            "matched_axis_deg": float(axes[k]), "matched_r": float(rs[k])}


def summarise(results: dict, quick: bool) -> dict:
    s = sweep(quick)
    bins = s["bins"]
    maps = _maps(results, s)
    axes = np.arange(-180.0, 180.0, 2.5)
    templates = np.array([rotation_template(a, bins) for a in axes])
    cells = []
    for k in range(geometry.N_VS):
        dend = maps["vertical"][:, :, k]
        axon = maps["vertical"][:, :, geometry.N_CELLS + k]
        # the rotation whose zero-crossing lies 90 deg to the cell's left drives it hardest
        expected = float(geometry.VS_CENTRES_DEG[k]) - 90.0
        cells.append({"cell": geometry.CELL_NAMES[k], "column_az_deg": float(geometry.VS_CENTRES_DEG[k]),
                      "expected_axis_deg": expected,
                      "dendrite": _field_metrics(dend, bins, expected, axes, templates),
                      "axon": _field_metrics(axon, bins, expected, axes, templates)})
    filled = np.isfinite(maps["vertical"][:, :, 0])
    _, inside = bin_directions(bins)

    def lists(a):
        return np.where(np.isfinite(a), a, None).tolist()

    return {
        "sweep": {**s, "square_deg": PAPER["square_deg"], "speed_dps": PAPER["speed_dps"]},
        "coverage": float(filled[inside].mean()),
        "cells": cells,
        "maps": {"dendrite_vertical": lists(np.moveaxis(maps["vertical"][:, :, :geometry.N_VS], 2, 0)),
                 "axon_vertical": lists(np.moveaxis(maps["vertical"][:, :, geometry.N_CELLS:], 2, 0)),
                 "dendrite_horizontal": lists(np.moveaxis(maps["horizontal"][:, :, :geometry.N_VS], 2, 0))},
        "paper": PAPER,
    }


def text(summary: dict) -> str:
    lines = [f"Receptive fields ({summary['sweep']['bins']}x{summary['sweep']['bins']} equisolid bins, "
             f"{100 * summary['coverage']:.0f} % of the hemisphere's bins visited)",
             "cell   column   dendrite centre width  r(rot)  | axon centre width  r(rot)  best axis (r)"]
    for c in summary["cells"]:
        dd, ax = c["dendrite"], c["axon"]
        lines.append(f"{c['cell']:5} {c['column_az_deg']:+7.1f}°  {dd['centre_az_deg']:+7.1f}° {dd['width_deg']:5.1f}°"
                     f"  {dd['template_r']:5.2f}  | {ax['centre_az_deg']:+7.1f}° {ax['width_deg']:5.1f}°  "
                     f"{ax['template_r']:5.2f}  {ax['matched_axis_deg']:+7.1f}° ({ax['matched_r']:.2f})")
    return "\n".join(lines)
