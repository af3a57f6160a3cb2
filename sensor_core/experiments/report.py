"""Figures (PNG, matplotlib's Agg backend) and docs/results.md from the experiment summaries.

matplotlib is the `experiments` extra: the pipeline never needs it, and it is imported only when a
figure is drawn.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .. import geometry

#: the figure files of each experiment, in the order of DRAW's functions (the paper's estimator
#: first, then the gradient estimator's)
FIGURES = {"velocity-tuning": ["fig5_velocity_tuning.png"],
           "receptive-fields": ["fig6_7_receptive_fields.png"],
           "axis": ["fig9_axis_vs_rate.png", "fig9_axis_vs_rate_gradient.png"],
           "rate": ["fig10_rate_response.png", "fig10_rate_response_gradient.png"]}


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        raise RuntimeError("figures need matplotlib: pip install 'vs-groundstation[experiments]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _nan(values):
    return np.array([math.nan if v is None else v for v in values], dtype=float)


def velocity_figure(summary: dict, path: Path) -> None:
    plt = _pyplot()
    fig, (ax_v, ax_f) = plt.subplots(1, 2, figsize=(10, 4))
    for c, colour in zip(summary["curves"].values(), ("tab:blue", "tab:orange", "tab:green")):
        lab = f"λ = {c['wavelength_deg']:g}°"
        ax_v.errorbar(c["velocity_dps"], c["response"], yerr=c["std"], fmt="o-", ms=3, color=colour, label=lab)
        ax_v.axvline(c["velocity_optimum_dps"], color=colour, lw=0.8)
        ax_v.axvline(c["paper_velocity_optimum_dps"], color=colour, lw=0.8, ls=":")
        ax_f.errorbar(c["tf_hz"], c["response"], yerr=c["std"], fmt="o-", ms=3, color=colour, label=lab)
    th = summary["theory"]
    ax_f.plot(th["tf_hz"], th["response"], "k--", lw=1, label="theory (discrete filters)")
    ax_f.axvline(summary["paper"]["tf_optimum_hz"], color="grey", ls=":", lw=1, label="paper 7.3 Hz")
    ax_v.set(xscale="log", xlabel="velocity (°/s)", ylabel="normalised VS7 response",
             title="a  velocity tuning (solid: ours, dotted: paper's optima)")
    ax_f.set(xscale="log", xlabel="temporal frequency (Hz)", title="b  temporal-frequency tuning")
    for ax in (ax_v, ax_f):
        ax.axhline(0, color="k", lw=0.5)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def receptive_field_figure(summary: dict, path: Path) -> None:
    plt = _pyplot()
    dend = np.array(summary["maps"]["dendrite_vertical"], dtype=float)
    axon = np.array(summary["maps"]["axon_vertical"], dtype=float)
    fig, axes = plt.subplots(2, geometry.N_VS, figsize=(15, 3.6))
    for row, (maps, name) in enumerate(((dend, "dendrite"), (axon, "axon terminal"))):
        for k in range(geometry.N_VS):
            m = maps[k]
            lim = np.nanmax(np.abs(m)) or 1.0
            ax = axes[row, k]
            ax.imshow(m, cmap="RdBu_r", vmin=-lim, vmax=lim, extent=(-1, 1, -1, 1), interpolation="nearest")
            ax.add_patch(plt.Circle((0, 0), 1, fill=False, lw=0.5, color="k"))
            x = math.sin(math.radians(geometry.VS_CENTRES_DEG[k]) / 2) / math.sin(math.pi / 4)
            ax.axvline(x, color="k", lw=0.4, ls=":")
            ax.set_xticks([])
            ax.set_yticks([])
            if row == 0:
                ax.set_title(geometry.CELL_NAMES[k], fontsize=9)
            if k == 0:
                ax.set_ylabel(name, fontsize=9)
    fig.suptitle("Receptive fields, vertical component (red: downward motion excites), frontal hemisphere "
                 "in equisolid bins; dotted: the cell's column", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig9(summary: dict, path: Path, key: str, error: bool, title: str) -> None:
    """Fig. 9's grid of scenes from summary[key] (one camera) and summary[key + "_fused"] (two
    cameras): per true axis the estimate against the rate, or with `error` the estimate minus the truth."""
    plt = _pyplot()
    scenes = list(summary[key])
    rates = summary["sweep"]["fig9_rates"]
    cols = min(3, len(scenes))
    rows = math.ceil(len(scenes) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3.3 * rows), squeeze=False, sharey=True)
    cmap = plt.get_cmap("coolwarm")
    for i, sc in enumerate(scenes):
        ax = axes[i // cols, i % cols]
        per_axis = summary[key][sc]
        fused = summary.get(f"{key}_fused", {}).get(sc, {})
        for j, (a, est) in enumerate(per_axis.items()):
            colour = cmap(j / max(1, len(per_axis) - 1))
            offset = float(a) if error else 0.0
            ax.plot(rates, _nan(est) - offset, "o-", ms=2.5, lw=1, color=colour, label=f"{float(a):+.0f}°")
            if a in fused:
                ax.plot(rates, _nan(fused[a]) - offset, "x:", ms=2.5, lw=1, color=colour)
            if not error:
                ax.axhline(float(a), color=colour, lw=0.6, ls="--")
        if error:
            ax.axhline(0, color="k", lw=0.6, ls="--")
        ax.set(title=f"scene {sc}", xlabel="rate (°/s)")
        ax.grid(alpha=0.3)
        if i % cols == 0:
            ax.set_ylabel("axis error, estimate − truth (°)" if error else "axis estimate (°)")
    for k in range(len(scenes), rows * cols):
        axes[k // cols, k % cols].axis("off")
    axes[0, -1].legend(fontsize=6, title="true axis", title_fontsize=6, loc="lower right")
    fig.suptitle(title + ("\no solid: camera 0 alone, x dotted: two cameras fused" if summary.get(f"{key}_fused") else ""),
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def axis_figure(summary: dict, path: Path) -> None:
    _fig9(summary, path, "fig9", False,
          "The paper's estimator: axis estimate against rate (dashed: truth), calibrated, float arithmetic")


def gradient_axis_figure(summary: dict, path: Path) -> None:
    """Fig. 9 for the gradient estimator, as its error (estimate - truth): its estimates lie within a
    fraction of a degree of the truth, invisible on the scale of the axes themselves."""
    _fig9(summary, path, "fig9_gradient", True,
          "The gradient estimator: axis error against rate, float arithmetic (the paper's estimator: Fig. 9)")


def rate_figure(summary: dict, path: Path) -> None:
    plt = _pyplot()
    rates = np.array(summary["sweep"]["rates"])
    fig, (ax_s, ax_r) = plt.subplots(1, 2, figsize=(11, 4))
    lo, hi = summary["paper"]["peak_range_dps"]
    ax_s.axvspan(lo, hi, color="grey", alpha=0.15, label="paper's peaks")
    for sc, v in summary["scenes"].items():
        m, s = _nan(v["slope_mean"]), _nan(v["slope_std"])
        line, = ax_s.plot(rates, m, "o-", ms=2.5, label=f"{sc} (peak {v['peak_dps']:.0f} °/s)")
        ax_s.fill_between(rates, m - s, m + s, color=line.get_color(), alpha=0.2)
        rm, rs = _nan(v["rate_mean"]), _nan(v["rate_std"])
        ax_r.plot(rates, rm, "o-", ms=2.5, color=line.get_color(), label=sc)
        ax_r.fill_between(rates, rm - rs, rm + rs, color=line.get_color(), alpha=0.2)
        if "two_cameras" in v:
            first = sc == next(iter(summary["scenes"]))
            ax_r.plot(rates, _nan(v["two_cameras"]["fused_rate_mean"]), "x:", ms=3, color=line.get_color(),
                      label="two cameras fused (x dotted)" if first else None)
    ax_r.plot(rates, rates, "k--", lw=1, label="truth")
    ax_s.set(xscale="log", yscale="log", xlabel="roll rate (°/s)", ylabel="|slope| at the crossing (axon units/°)",
             title="a  the paper's raw rate signal (mean ± sd over panoramas)")
    ax_r.set(xscale="log", yscale="log", xlabel="roll rate (°/s)", ylabel="calibrated rate (°/s)",
             title="b  the paper's calibrated estimate (flagged frames left out)")
    for ax in (ax_s, ax_r):
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def gradient_rate_figure(summary: dict, path: Path) -> None:
    """Fig. 10 for the gradient estimator: its raw fit, what it reports, and both estimators' ratios."""
    plt = _pyplot()
    rates = np.array(summary["sweep"]["rates"])
    fig, (ax_a, ax_b, ax_c) = plt.subplots(1, 3, figsize=(16, 4.4))
    first = next(iter(summary["scenes"]), None)
    for sc, v in summary["scenes"].items():
        g = v["gradient"]
        m, s = _nan(g["raw_rate_mean"]), _nan(g["raw_rate_std"])
        line, = ax_a.plot(rates, m, "o-", ms=2.5, label=sc)
        colour = line.get_color()
        ax_a.fill_between(rates, m - s, m + s, color=colour, alpha=0.2)
        withheld = np.array(g["withheld"]) >= 0.5
        ax_a.plot(rates[withheld], m[withheld], "x", ms=7, mew=1.5, color="k",
                  label="rate withheld (beyond range) on ≥ half the panoramas" if sc == first else None)
        rm, rs = _nan(g["rate_mean"]), _nan(g["rate_std"])
        ax_b.plot(rates, rm, "o-", ms=2.5, color=colour, label=sc)
        ax_b.fill_between(rates, rm - rs, rm + rs, color=colour, alpha=0.2)
        fused = v.get("two_cameras_gradient", {}).get("fused_rate_mean")
        if fused is not None:
            ax_b.plot(rates, _nan(fused), "x:", ms=3, color=colour, label="two cameras fused (x dotted)" if sc == first else None)
        ax_c.plot(rates, rm / rates, "o-", ms=2.5, color=colour, label=f"{sc} gradient" if sc == first else sc)
        ax_c.plot(rates, _nan(v["rate_mean"]) / rates, "s--", ms=2, lw=0.8, color=colour, alpha=0.6,
                  label="paper's estimator (dashed)" if sc == first else None)
    for ax in (ax_a, ax_b):
        ax.plot(rates, rates, "k--", lw=1, label="truth")
    goal = summary.get("goals", {})
    if goal:
        e = goal["median_abs_rel_error"]
        ax_c.axhspan(1 - e, 1 + e, color="grey", alpha=0.15, label=f"±{100 * e:.0f} % (goal, median)")
        for ax in (ax_a, ax_b):
            ax.axvline(goal["monotone_to_dps"], color="grey", ls=":", lw=1)
    ax_a.set(xscale="log", yscale="log", xlabel="roll rate (°/s)", ylabel="least-squares rate (°/s)",
             title="a  raw fit, flagged frames included (mean ± sd over panoramas)")
    ax_b.set(xscale="log", yscale="log", xlabel="roll rate (°/s)", ylabel="reported rate (°/s)",
             title="b  gradient estimate (flagged frames left out)")
    ax_c.set(xscale="log", yscale="log", xlabel="roll rate (°/s)", ylabel="reported / true rate",
             title="c  both estimators, one camera")
    for ax in (ax_a, ax_b, ax_c):
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


#: the drawing functions of each experiment, one per file of FIGURES[name]
DRAW = {"velocity-tuning": [velocity_figure], "receptive-fields": [receptive_field_figure],
        "axis": [axis_figure, gradient_axis_figure], "rate": [rate_figure, gradient_rate_figure]}


def draw(name: str, summary: dict, out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f for f in FIGURES[name]]
    for fn, path in zip(DRAW[name], paths, strict=True):
        fn(summary, path)
    return paths


# --------------------------------------------------------------------------------------------
# results.md


def _f(v, fmt="{:.2f}"):
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


def markdown(summaries: dict, meta: dict) -> str:
    """docs/results.md: every figure and table with the paper's numbers beside ours."""
    out = ["# Results: the paper's experiments in simulation", "",
           f"Generated by `{meta['command']}` on {meta['date']} (sweep: {meta['sweep']}; "
           f"{meta['tasks']} tasks taking {meta['task_seconds'] / 60:.0f} worker-minutes to compute; this run "
           f"computed {meta['computed']} in {meta['seconds']:.0f} s with {meta['executor']} and took "
           f"{meta['cached']} from the cache; code fingerprint {meta['fingerprint']}). "
           "Do not edit by hand: rerun the command.", ""]
    out += _verdict(summaries)
    if "velocity-tuning" in summaries:
        v = summaries["velocity-tuning"]
        out += ["## Velocity and temporal-frequency tuning (paper Fig. 5)", "",
                f"Sine gratings (contrast {v['sweep']['contrast']}) drift downward over the whole field; "
                f"{v['sweep']['cell']}'s mean dendritic response over the second half of a 1-s run, "
                f"{len(v['sweep']['seeds'])} noise seeds per point (paper: n = {v['paper']['trials']}).", "",
                "| wavelength | velocity optimum, ours | paper | temporal-frequency optimum, ours | paper |",
                "|---|---|---|---|---|"]
        for c in v["curves"].values():
            out.append(f"| {c['wavelength_deg']:g}° | {c['velocity_optimum_dps']:.0f} °/s | "
                       f"{c['paper_velocity_optimum_dps']:.0f} °/s | {c['tf_optimum_hz']:.2f} Hz | "
                       f"{v['paper']['tf_optimum_hz']} Hz |")
        out += ["", f"Theory for the discrete filters (τ_lp 45 ms, τ_hp 33 ms at 350 frames/s): "
                f"{v['theory']['tf_optimum_hz']:.2f} Hz.", "", "![Fig. 5](fig5_velocity_tuning.png)", ""]
    if "receptive-fields" in summaries:
        r = summaries["receptive-fields"]
        out += ["## Receptive fields of VS1–VS10 (paper Figs. 6 and 7)", "",
                f"A {r['sweep']['square_deg']}° square sweeps the frontal hemisphere at {r['sweep']['speed_dps']:.0f} °/s "
                f"along {r['sweep']['lines']} meridians and {r['sweep']['lines']} parallels, both ways, "
                f"{len(r['sweep']['seeds'])} noise seeds; responses filed in {r['sweep']['bins']}×{r['sweep']['bins']} "
                f"equisolid bins ({100 * r['coverage']:.0f} % of the hemisphere's bins visited; paper: n = "
                f"{r['paper']['trials']}). Centre: azimuth of the positive lobe's centroid; width: its spread in azimuth "
                "(weighted sd); r(rotation): correlation with the flow field of the rotation that drives the cell "
                "hardest (axis 90° to its left); best axis: the equatorial rotation whose flow correlates best.", "",
                "| cell | column | dendrite centre | width | r(rotation) | axon centre | width | r(rotation) | axon best axis (r) |",
                "|---|---|---|---|---|---|---|---|---|"]
        for c in r["cells"]:
            d, a = c["dendrite"], c["axon"]
            out.append(f"| {c['cell']} | {c['column_az_deg']:+.1f}° | {_f(d['centre_az_deg'], '{:+.1f}°')} | "
                       f"{_f(d['width_deg'], '{:.1f}°')} | {_f(d['template_r'])} | "
                       f"{_f(a['centre_az_deg'], '{:+.1f}°')} | {_f(a['width_deg'], '{:.1f}°')} | {_f(a['template_r'])} | "
                       f"{_f(a['matched_axis_deg'], '{:+.0f}°')} ({_f(a['matched_r'])}) |")
        out += ["", "![Figs. 6 and 7](fig6_7_receptive_fields.png)", ""]
    if "axis" in summaries:
        out += _axis_markdown(summaries["axis"])
    if "rate" in summaries:
        out += _rate_markdown(summaries["rate"])
    out += _comparison_markdown(summaries)
    out += _flight_markdown(summaries)
    out += _alignment_markdown(summaries)
    return "\n".join(out) + "\n"


CONTROL_REMOVES = {"D-no-sky": "its sky (ground texture everywhere)", "E-no-trunks": "its tree trunks"}
CONTROL_MECHANISM = {
    "D-no-sky": "Our reading: the sky is almost textureless, so the side of the view that the rotation "
                "fills with sky loses its response, the profile becomes lopsided and its crossing slides "
                "towards the textured side.",
    "E-no-trunks": "Our reading: long straight edges tilted by the rotation move sideways across the "
                   "detectors, which only see motion across an edge (the aperture problem), so part of that "
                   "motion reads as vertical, strongest near the axis, on the two cells that fix the crossing. "
                   "A contrast error could only scale a cell's response; here the trunk columns' responses "
                   "change sign (colleague's offline study).",
}


def _verdict(summaries: dict) -> list[str]:
    """The goals of issue 6 and the paper's figures against ours, with the reasons for each miss."""
    out = ["## Summary", "", "| what | paper | ours | goal | verdict |", "|---|---|---|---|---|"]
    why = []
    if "velocity-tuning" in summaries:
        v = summaries["velocity-tuning"]
        ours = ", ".join(f"{c['velocity_optimum_dps']:.0f}" for c in v["curves"].values())
        paper = ", ".join(f"{c['paper_velocity_optimum_dps']:.0f}" for c in v["curves"].values())
        tf = [c["tf_optimum_hz"] for c in v["curves"].values()]
        waves = ", ".join(f"{c['wavelength_deg']:g}" for c in v["curves"].values())
        out.append(f"| velocity optima (°/s), λ = {waves}° "
                   f"| {paper} | {ours} | – | temporal-frequency optimum {min(tf):.2f}–{max(tf):.2f} Hz "
                   f"(paper {v['paper']['tf_optimum_hz']} Hz) |")
    if "receptive-fields" in summaries:
        cells = summaries["receptive-fields"]["cells"]
        rd = np.nanmean([c["dendrite"]["template_r"] for c in cells])
        ra = np.nanmean([c["axon"]["template_r"] for c in cells])
        wd = np.nanmean([c["dendrite"]["width_deg"] for c in cells])
        wa = np.nanmean([c["axon"]["width_deg"] for c in cells])
        out.append(f"| receptive fields | axon fields broader than dendritic ones, like rotation flow fields "
                   f"| width {wd:.1f}° → {wa:.1f}°, correlation with the rotation's flow field {rd:.2f} → {ra:.2f} "
                   f"| – | {'as in the paper' if ra > rd and wa > wd else '**differs**'} |")
    if "axis" in summaries:
        a = summaries["axis"]
        for r in a["table"]:
            ours = r["float"]["rmsd_deg"]
            better = r["paper_rmsd_deg"] / ours if ours > 0 else math.nan
            out.append(f"| axis RMSD, scene {r['scene']} ({r['kind']}) | {r['paper_rmsd_deg']:.2f}° | "
                       f"{_f(ours)}° (fixed {_f(r['fixed']['rmsd_deg'])}°, raw {_f(r['float']['raw_rmsd_deg'])}°) | "
                       f"≤ {r['goal_deg']:.1f}° | {'met' if r['meets_goal'] else '**missed**'}; "
                       f"{better:.1f}× smaller than the paper's |")
        two = [r for r in a["table"] if "two_cameras" in r]
        if two:
            fused = "/".join(_f(r["two_cameras"]["fused"]["shipped"]["rmsd_deg"]) for r in two)
            alone = "/".join(_f(r["two_cameras"]["camera0"]["rmsd_deg"]) for r in two)
            missed2 = [r["scene"] for r in two if not r["two_cameras"]["meets_goal"]]
            better = [r["scene"] for r in two
                      if r["two_cameras"]["fused"]["shipped"]["rmsd_deg"] < r["two_cameras"]["camera0"]["rmsd_deg"]]
            out.append(f"| axis RMSD with two cameras, fused, {'/'.join(r['scene'] for r in two)} | \"added robustness\", "
                       f"no numbers | {fused}° (camera 0 alone {alone}°) | ≤ 2.0° / ≤ 4.0° | "
                       + (f"**missed** on {', '.join(missed2)}" if missed2 else "met on every scene")
                       + f"; better than one camera on {', '.join(better) or 'none'} |")
        missed = [r["scene"] for r in a["table"] if not r["meets_goal"]]
        if missed:
            quiet = a["effects"].get("noise-0", {})
            noisy = a["effects"].get("noise-1", {})
            evidence = "; ".join(f"{sc}: {_f(noisy[sc]['rmsd_deg'])}° with the camera's noise, "
                                 f"{_f(quiet[sc]['rmsd_deg'])}° without" for sc in missed if sc in quiet and sc in noisy)
            why.append(f"- **Axis on {', '.join(missed)}.** The errors come from the scene, not from sensor noise "
                       f"(coarser grid: {evidence}).")
            for c, v in a.get("controls", {}).items():
                base = a["effects"]["coupling-shipped"].get(v["base"])
                if v["base"] in missed and base:
                    why.append(f"  - {v['base']} without {CONTROL_REMOVES.get(c, c)} (control {c}, the panorama otherwise identical): "
                               f"{_f(v['rmsd_deg'])}° instead of {_f(base['rmsd_deg'])}° on the coarser grid. "
                               + CONTROL_MECHANISM.get(c, ""))
            why.append("  - The ARM sees only 10 VS and 3 HS sums; with one constant axis a cell's texture-made "
                       "signal cannot be told from its share of the rotation. Weaker coupling plus a correction for "
                       "the profile's asymmetry brought D under 4° in a colleague's offline study but put A over 2° "
                       "and left E unchanged (docs/accuracy-and-speed.md#the-coupling); per-cell motion-energy sums or orientation-aware "
                       "sums on the FPGA would need a change of the ICD.")
    if "rate" in summaries:
        r = summaries["rate"]
        peaks = [v["peak_dps"] for v in r["scenes"].values() if math.isfinite(v["peak_dps"])]
        lo, hi = r["paper"]["peak_range_dps"]
        inside = all(lo <= p <= hi for p in peaks)
        out.append(f"| rate response peak | {lo:.0f}–{hi:.0f} °/s | {min(peaks):.0f}–{max(peaks):.0f} °/s (median per scene) "
                   f"| – | {'within the paper’s range' if inside else 'partly outside the paper’s range'} |")
        ratios = [v["median_ratio"] for v in r["scenes"].values() if math.isfinite(v["median_ratio"])]
        e_lo, e_hi = r["error_range_dps"]
        o = r["overall"]
        out.append(f"| rate estimate error, {e_lo:.0f}–{e_hi:.0f} °/s (the paper's estimator) | not reported | median "
                   f"{100 * o['median_abs_rel_error']:.0f} % (90th percentile {100 * o['p90_abs_rel_error']:.0f} %) "
                   f"| stated | estimate/truth {min(ratios):.2f}–{max(ratios):.2f} across scenes |")
        f2 = r.get("two_cameras", {}).get("fused-shipped")
        if f2:
            out.append(f"| rate estimate error with two cameras, fused | not reported | median "
                       f"{100 * f2['median_abs_rel_error']:.0f} % (90th percentile {100 * f2['p90_abs_rel_error']:.0f} %) "
                       f"| stated | camera 0 alone: the row above |")
        why.append(f"- **Rate.** The slope at the crossing grows with the square of the scene's contrast, so one "
                   f"calibration reads a contrast-rich scene high and a dull one low (median estimate/truth "
                   f"{min(ratios):.2f}–{max(ratios):.2f} across the scenes). The paper calls its slope \"a crude "
                   "estimate of the rate\", notes the EMD's quadratic dependence on contrast, and shows the rate "
                   "only as a bell-shaped response, without an error. Nothing the ARM receives of the VS "
                   "profile measures the contrast; the gradient estimator (below) reads the rate from image "
                   "sums in which the contrast cancels.")
        flagged = {sc: v["flagged_fast"] for sc, v in r["scenes"].items() if math.isfinite(v.get("flagged_fast", math.nan))}
        if flagged and min(flagged.values()) < 0.9:
            why.append(f"- **Saturation flag.** At ≥ {r['fast_dps']:.0f} °/s, beyond every scene's optimum, the "
                       "\"rate beyond the velocity optimum\" flag withholds the rate (no valid rate in the trial's "
                       "window) in " + ", ".join(f"{sc} {100 * f:.0f} %" for sc, f in flagged.items())
                       + " of the trials. It judges the profile's shape (|slope| / RMS) against a threshold taken "
                       "from the calibration scenes; where it does not fire, a fast rotation reads as a slow one "
                       "with nothing to warn the user.")
    rows, misses = _comparison_verdict(summaries)
    out += rows
    why += misses
    if "alignment" in summaries:
        al = summaries["alignment"]
        out.append(f"| axis with a lens ±2 % / ±1 px, aligned against the gyro (the gradient estimator) | – | worst "
                   f"held-out RMS {_f(al['gradient_worst_aligned_rms_deg'])}° (without the gyro "
                   f"{_f(al['gradient_worst_without_rms_deg'])}°) | ≤ {al['goal_deg']:g}° | "
                   f"{'met' if al['meets_goal'] else '**missed**'} |")
    out += _flight_goal_rows(summaries)
    rows, misses = _translation_goal_rows(summaries)
    out += rows
    why += misses
    out += _pure_rotation_goal_rows(summaries)
    out.append("")
    if why:
        out += ["Where we miss, and why:", "", *why, ""]
    return out


def _flight_goal_rows(summaries: dict) -> list[str]:
    """Summary rows of the flight experiments' goals (flight.FLICKER_GOAL, NOISE_GOAL): the gradient
    estimator, camera 0 and fused, on every scene of the condition."""
    from .flight import CAMERA_SETS, FLICKER_GOAL, NOISE_GOAL
    names = {"one": "camera 0", "fused": "fused"}
    rows = []
    for name, goal, what, limit in (
            ("flicker", FLICKER_GOAL, "100 Hz flicker at 20 % depth", "axis ≤ 0.5°, rate ≤ 3 %, ≥ 90 % of frames valid"),
            ("noise", NOISE_GOAL, "light ×0.1 with the sensor's noise through the gain (settled)", "rate ≤ 10 %")):
        if name not in summaries:
            continue
        cells, met = [], True
        for key, t in summaries[name]["table"].items():
            label, _, scene = key.split("|")
            if label != goal["condition"]:
                continue
            for cams in CAMERA_SETS:
                x = t["gradient"][cams]
                valid = 1.0 - x["flagged_fraction"]
                ok = x["rate_median_error"] <= goal["rate_median_error"] and (
                    "axis_rmsd_deg" not in goal or (x["axis_rmsd_deg"] <= goal["axis_rmsd_deg"]
                                                    and valid >= goal["valid_fraction"]))
                met = met and ok
                cells.append(f"{scene} {names[cams]} {_f(x['axis_rmsd_deg'])}° / {100 * x['rate_median_error']:.1f} % / "
                             f"{100 * valid:.0f} % valid")
        rows.append(f"| {what}, the gradient estimator (axis RMSD / rate median error / valid) | – | {'; '.join(cells)} "
                    f"| {limit} | {'met' if met else '**missed**'} |")
    return rows


#: pure rotation with ideal optics (Table 1's sweep, Fig. 10's rolls), the gradient estimator, one
#: camera, every scene
PURE_ROTATION_GOAL = {"axis_rmsd_deg": 0.3, "rate_median_error": 0.03}


def _pure_rotation_goal_rows(summaries: dict) -> list[str]:
    """The summary row of PURE_ROTATION_GOAL: the axis RMSD over Table 1's sweep (float and fixed)
    and the rate's median error over the rolls, per scene."""
    a, r = summaries.get("axis", {}).get("comparison"), summaries.get("rate", {}).get("comparison")
    if not a or not r or "gradient-1" not in r:
        return []
    g = PURE_ROTATION_GOAL
    cells, met = [], True
    for sc, v in a["scenes"].items():
        axis = max(v["gradient"]["float_deg"], v["gradient"]["fixed_deg"])
        rate = r["gradient-1"]["scenes"].get(sc, {}).get("median_abs_rel_error", math.nan)
        met = met and axis <= g["axis_rmsd_deg"] and rate <= g["rate_median_error"]
        cells.append(f"{sc} {_f(axis)}° / {100 * rate:.1f} %")
    return [f"| pure rotation, ideal optics, the gradient estimator, one camera (axis RMSD, the worse of float "
            f"and fixed / rate median error) | – | {'; '.join(cells)} | axis ≤ {g['axis_rmsd_deg']:g}°, rate ≤ "
            f"{100 * g['rate_median_error']:g} % | {'met' if met else '**missed**'} |"]


def _translation_goal_rows(summaries: dict) -> tuple[list[str], list[str]]:
    """The summary rows of flight.TRANSLATION_GOAL (the gradient estimator, camera 0 and fused, over
    the translation experiment's worlds, scenes and directions), and why they are missed. Each
    condition is within the goal, withheld (more frames flagged than the goal allows, the readings
    off), or off without a flag."""
    from .flight import CAMERA_SETS, TRANSLATION_GOAL as G
    if "translation" not in summaries:
        return [], []
    names = {"one": "camera 0", "fused": "fused"}
    table = summaries["translation"]["table"]

    def conditions(v_list):
        for key, t in table.items():
            label, world, scene = key.split("|")
            direction, v = label.rsplit(" ", 1)
            if direction != "none" and float(v) in v_list:
                yield f"{direction} {v} {world} {scene}", t

    def accurate(x, cams):
        return x["axis_rmsd_deg"] <= G[cams]["axis_rmsd_deg"] and x["rate_median_error"] <= G[cams]["rate_median_error"]

    def cell(x):
        return f"{_f(x['axis_rmsd_deg'], '{:.1f}')}° / {100 * x['rate_median_error']:.0f} % / {100 * x['flagged_fraction']:.0f} %"

    rows, why, unflagged, withheld_total = [], [], [], 0
    slow = [v for v in sorted({float(k.split("|")[0].rsplit(" ", 1)[1]) for k in table}) if 0 < v <= G["slow_v_over_d"]]
    for what, v_list, or_flagged, limit in (
            (f"translation at v/D ≤ {G['slow_v_over_d']:g} rad/s, every direction, with Table 1's rotations", slow,
             False, f"camera 0 ≤ {G['one']['axis_rmsd_deg']:g}° and ≤ {100 * G['one']['rate_median_error']:g} %, fused "
                    f"≤ {G['fused']['axis_rmsd_deg']:g}° and ≤ {100 * G['fused']['rate_median_error']:g} %, at most "
                    f"{100 * G['flagged_fraction']:g} % of frames flagged"),
            (f"translation at v/D {G['fast_v_over_d']:g} rad/s, with Table 1's rotations", [G["fast_v_over_d"]],
             True, "the same, or flagged")):
        cells, met = [], True
        for cams in CAMERA_SETS:
            within, withheld, off = [], [], []
            for name, t in conditions(v_list):
                x = t["gradient"][cams]
                flagged = x["flagged_fraction"] > G["flagged_fraction"]
                if (accurate(x, cams) and not flagged) or (
                        or_flagged and x["flagged_fraction"] >= 1.0 - G["flagged_fraction"]):
                    within.append(name)
                elif flagged:
                    withheld.append(name)
                else:
                    off.append((x["axis_rmsd_deg"], name, x))
            n = len(within) + len(withheld) + len(off)
            if not n:
                continue
            withheld_total += len(withheld)
            met = met and len(within) == n
            text = f"{names[cams]}: {len(within)} of {n} within, {len(withheld)} withheld, {len(off)} off unflagged"
            if off:
                worst = max(off, key=lambda o: o[0])
                text += f" (the worst {worst[1]} {cell(worst[2])})"
                unflagged.append(len(off))
            cells.append(text)
        rows.append(f"| {what}, the gradient estimator (axis RMSD / rate median error / flagged) | – | {'; '.join(cells)} "
                    f"| {limit} | {'met' if met else '**missed**'} |")
    fast = G["fast_v_over_d"]
    cells, met = [], True
    for cams in CAMERA_SETS:
        worst, bad, n = None, 0, 0
        for name, t in conditions([fast]):
            x = t["gradient"][cams]
            n += 1
            phantom = x["phantom_dps"] if x["phantom_unflagged_fraction"] > G["flagged_fraction"] else 0.0
            if math.isfinite(phantom) and phantom > G["phantom_dps"]:
                bad += 1
                if worst is None or phantom > worst[0]:
                    worst = (phantom, name, x["phantom_unflagged_fraction"])
        met = met and bad == 0
        cells.append(f"{names[cams]}: {n - bad} of {n} within or flagged" + (
            f", the worst {worst[1]} {worst[0]:.1f} °/s ({100 * worst[2]:.0f} % of frames unflagged)" if worst else ""))
    rows.append(f"| pure translation at v/D {fast:g} rad/s, the gradient estimator (the rotation reported) | – | "
                f"{'; '.join(cells)} | ≤ {G['phantom_dps']:g} °/s, or flagged | {'met' if met else '**missed**'} |")
    if any("**missed**" in r for r in rows):
        why.append("- **Translation.** The rotation's fit reads the flow that translation adds near surfaces partly as "
                   "rotation. The gradient estimator withholds a reading where a joint fit of rotation and translation "
                   "with one inverse depth disagrees with it beyond the stated accuracy (\"translation dominant\", "
                   f"docs/conventions.md section 13.3). Of the rotating conditions above that miss, {withheld_total} are "
                   f"withheld (more frames flagged than the goal allows) and {sum(unflagged)} are off without a flag: "
                   "what both fits get wrong alike, such as a ground plane, whose inverse depth grows towards the "
                   "ground and is zero at the sky, passes, and so do errors just over the goal at low rates (the "
                   "check's threshold is in °/s: 2 °/s + 3 %, while 2° of axis at 30 °/s is 1 °/s).")
    return rows, why


def _listing(missed: dict, fmt) -> str:
    return ", ".join(f"{sc} {fmt(v)}" for sc, v in missed.items())


def _comparison_goals(summaries: dict) -> list[tuple[str, dict]]:
    """The comparison's goals, each with its verdict per (estimator, cameras): (met, measured figure
    where missed); None where the goal does not apply."""
    goals = []
    if "axis" in summaries and "comparison" in summaries["axis"]:
        c = summaries["axis"]["comparison"]
        g = c["goal_deg"]
        by_goal: dict[float, list[str]] = {}
        for sc in c["scenes"]:
            by_goal.setdefault(g[sc], []).append(sc)
        name = " and ".join(f"{'/'.join(scs)} ≤ {goal:.1f}°" for goal, scs in by_goal.items())
        verdict = {}
        for est, m in c["met"].items():
            verdict[(est, 1)] = (m["one_camera"], _listing(m["missed_one_camera"], lambda v: f"{_f(v)}°"))
            verdict[(est, 2)] = (m["two_cameras"], _listing(m["missed_two_cameras"], lambda v: f"{_f(v)}°"))
        goals.append((f"axis RMSD over Table 1's sweep, {name} (one camera: float and fixed)", verdict))
        verdict = {}
        for est, m in c["met"].items():
            verdict[(est, 1)] = (m["fixed_float"], _listing(m["missed_fixed_float"], lambda v: f"{_f(v, '{:+.2f}')}°"))
            verdict[(est, 2)] = None
        goals.append((f"fixed point within {c['fixed_float_tolerance_deg']:.1f}° of float (axis RMSD, every scene)", verdict))
    if "rate" in summaries and "comparison" in summaries["rate"]:
        r = summaries["rate"]
        lo, hi = r["error_range_dps"]
        gl = r["goals"]
        verdict_e, verdict_m, verdict_v = {}, {}, {}
        for c in r["comparison"].values():
            key = (c["estimator"], c["cameras"])
            if "meets_valid_error" in c:
                verdict_v[key] = (c["meets_valid_error"], _listing(c["missed_valid_error"],
                                                                   lambda v: f"{_f(100 * v, '{:.0f}')} % off"))
            verdict_e[key] = (c["meets_error"], _listing(c["missed_error"], lambda v: f"{_f(100 * v, '{:.0f}')} %"))
            verdict_m[key] = (c["meets_monotone"], _listing(
                c["missed_monotone"], lambda v: f"monotone to {v['monotone_to_dps']:.0f} °/s"
                + (f", {v['unflagged_beyond']} unflagged beyond" if v["unflagged_beyond"] else "")))
        goals.append((f"rate: median relative error over {lo:.0f}–{hi:.0f} °/s ≤ {100 * gl['median_abs_rel_error']:.0f} % "
                      "on every scene", verdict_e))
        goals.append((f"rate response monotone to ≥ {gl['monotone_to_dps']:.0f} °/s, flagged invalid beyond "
                      "(every panorama)", verdict_m))
        if verdict_v:
            goals.append((f"no valid rate more than {100 * gl['max_valid_error']:.0f} % off, "
                          f"{r['sweep']['rates'][0]:.0f}–{r['sweep']['rates'][-1]:.0f} °/s (every panorama)", verdict_v))
    return goals


def _comparison_verdict(summaries: dict) -> tuple[list[str], list[str]]:
    """Summary-table rows for the comparison's goals (the gradient estimator, one and two cameras),
    and, for every goal the gradient estimator misses, the measured figure."""
    rows, misses = [], []
    for goal, verdict in _comparison_goals(summaries):
        cells = []
        for cameras in (1, 2):
            v = verdict.get(("gradient", cameras))
            if v is not None:
                cells.append(f"{'one camera' if cameras == 1 else 'two cameras'} "
                             + ("met" if v[0] else f"**missed** ({v[1]})"))
        paper = verdict.get(("paper", 1))
        rows.append(f"| {goal}, the gradient estimator | – | {'; '.join(cells)} | the comparison's | "
                    f"paper's estimator, one camera: {'met' if paper and paper[0] else 'missed' if paper else '–'} |")
        for cameras in (1, 2):
            v = verdict.get(("gradient", cameras))
            if v is not None and not v[0]:
                cause = next((text for key, text in GRADIENT_MISS_CAUSES.items() if key in goal), "")
                misses.append(f"- **Gradient estimator, {'one camera' if cameras == 1 else 'two cameras'}: {goal}.** "
                              f"Measured: {v[1]}." + (f" {cause}" if cause and cameras == 1 else ""))
    return rows, misses


#: why the gradient estimator misses a goal, as measured (the lead's reading of the run and of a
#: follow-up measurement), keyed by a word of the goal
GRADIENT_MISS_CAUSES: dict[str, str] = {}      # none missed in the last run (the fold-back of C at 1587 deg/s,
                                               # the cause of the last miss, is withheld since the noise sum)


def _comparison_markdown(summaries: dict) -> list[str]:
    """The paper's estimator against the gradient estimator: the goals, Table 1, the rate, the variants."""
    a, r = summaries.get("axis"), summaries.get("rate")
    if not ((a and "comparison" in a) or (r and "comparison" in r)):
        return []
    out = ["## The paper's estimator and the gradient estimator", "",
           "Every trial above gives both estimates from the same frames: the paper's (the VS profile's zero-crossing "
           "and slope, `sensor_core.estimator`) and this project's (eleven image-gradient sums on the FPGA, "
           "`sensor_core.gradient`, and their least-squares rotation on the ARM, `sensor_core.egomotion`; the "
           "pipeline's default). With two cameras the paper's fused estimate is `fusion.fuse` of the cameras' "
           "estimates and the gradient's is one least-squares fit of both cameras' low-passed sums in the body frame "
           "(`egomotion.fuse_sums`). The paper's columns are the tables above.", "",
           "| goal | paper's estimator, one camera | paper's, two cameras | gradient estimator, one camera | gradient, two cameras |",
           "|---|---|---|---|---|"]
    for goal, verdict in _comparison_goals(summaries):
        cells = []
        for key in (("paper", 1), ("paper", 2), ("gradient", 1), ("gradient", 2)):
            v = verdict.get(key)
            cells.append("–" if v is None else "met" if v[0] else f"**missed**: {v[1]}")
        out.append(f"| {goal} | " + " | ".join(cells) + " |")
    out.append("")
    if a and "comparison" in a:
        c = a["comparison"]
        out += ["### Axis (Table 1's sweep)", "",
                "RMSD over Table 1's trials, both estimators from the same trials; two cameras: fused (float). "
                "Bold: within the comparison's goal.", "",
                "| scene | goal | paper, float | paper, fixed | paper, two cameras | gradient, float | gradient, fixed | "
                "gradient, two cameras | gradient: camera 1 alone | gradient: mean error, worst trial (float) | "
                "\\|fixed − float\\|, paper / gradient |",
                "|---|---|---|---|---|---|---|---|---|---|---|"]
        rows = {row["scene"]: row for row in a["table"]}

        def cell(v, ok):
            return f"**{_f(v)}°**" if ok else f"{_f(v)}°"
        for sc, v in c["scenes"].items():
            p, q, goal = v["paper"], v["gradient"], v["goal_deg"]
            g = rows[sc]["gradient"]
            w = g["float"]["worst"]
            out.append(f"| {sc} | ≤ {goal:.1f}° | {cell(p['float_deg'], p['float_deg'] <= goal)} | "
                       f"{cell(p['fixed_deg'], p['fixed_deg'] <= goal)} | "
                       f"{cell(p['two_cameras_deg'], p['meets_goal_two_cameras'])} | "
                       f"{cell(q['float_deg'], q['float_deg'] <= goal)} | {cell(q['fixed_deg'], q['fixed_deg'] <= goal)} | "
                       f"{cell(q['two_cameras_deg'], q['meets_goal_two_cameras'])} | "
                       f"{_f(g['two_cameras']['camera1']['rmsd_deg'])}° | {_f(g['float']['mean_error_deg'], '{:+.2f}')}°, "
                       f"{w['axis']:+.0f}° at {w['rate']:.0f} °/s: {_f(w['abs_error_deg'], '{:.1f}°')} | "
                       f"{_f(abs(p['fixed_minus_float_deg']))}° / {_f(abs(q['fixed_minus_float_deg']))}° |")
        missing = {sc: v["gradient"]["missing"] for sc, v in c["scenes"].items() if any(v["gradient"]["missing"].values())}
        if missing:
            out += ["", "Trials without any valid gradient axis in their window: " + "; ".join(
                f"{sc}: " + ", ".join(f"{k} {n}" for k, n in m.items() if n) for sc, m in missing.items()) + "."]
        out += ["", "![Fig. 9, the gradient estimator](fig9_axis_vs_rate_gradient.png)", ""]
        out += _gradient_variants_markdown(a)
    if r and "comparison" in r:
        out += _rate_comparison_markdown(r)
    return out


def _gradient_variants_markdown(a: dict) -> list[str]:
    """The gradient estimator on the variants of the axis experiment (its coupling rows do not apply)."""
    s = a["sweep"]
    scenes = s["scenes"]
    names = {"noise-1": "camera noise ×1 (paper's 2.2 %)", "noise-0": "no camera noise", "noise-4": "camera noise ×4",
             "negative-rates": "negative rates (−30..−100 °/s)"}
    out = ["The gradient estimator on the variants (the coarser grid of the effects above; RMSD, paper's estimator in "
           "brackets; the coupling does not enter the gradient sums):", "",
           "| variant | " + " | ".join(scenes) + " |", "|---|" + "---|" * len(scenes)]
    for key, per in a.get("gradient_effects", {}).items():
        paper = a["effects"].get(key, {})
        out.append(f"| {names.get(key, key)} | " + " | ".join(
            f"{_f(per[sc]['rmsd_deg'])}° ({_f(paper.get(sc, {}).get('rmsd_deg'))}°)" for sc in scenes) + " |")
    rows = {row["scene"]: row for row in a["table"]}
    for seed in s["other_seeds"]:
        out.append(f"| panorama seed {seed} (Table 1's grid; two cameras: the coarser grid) | " + " | ".join(
            f"{_f(rows[sc]['gradient']['other_seeds'][str(seed)]['rmsd_deg'])}°, two cameras "
            f"{_f(rows[sc]['gradient']['other_seeds'][str(seed)]['two_cameras']['fused']['rmsd_deg'])}° "
            f"({_f(rows[sc]['other_seeds'][str(seed)])}°)" for sc in scenes) + " |")
    if a.get("controls"):
        out += ["", "| control | gradient | paper's | the scene itself, gradient / paper's |", "|---|---|---|---|"]
        base = a.get("gradient_effects", {}).get("noise-1", {})
        for name, v in a["controls"].items():
            b, pb = base.get(v["base"]), a["effects"]["coupling-shipped"].get(v["base"])
            out.append(f"| {name} | {_f(v['gradient']['rmsd_deg'])}° | {_f(v['rmsd_deg'])}° | "
                       + (f"{_f(b['rmsd_deg'])}° / {_f(pb['rmsd_deg'])}°" if b and pb else "–") + " |")
    if any("gradient" in v for v in a["illumination"].values()):
        out += ["", "Illumination changes (as above), the gradient estimator: axis shift against constant light "
                "(median / largest) and valid share (constant light in brackets).", "",
                "| change | 0.5 s before | 0.25 s after | 2.5–3 s after |", "|---|---|---|---|"]
        for ch, v in a["illumination"].items():
            g = v.get("gradient")
            if g is not None:
                out.append(_illumination_row(ch, g))
    out.append("")
    return out


def _rate_comparison_markdown(r: dict) -> list[str]:
    lo, hi = r["error_range_dps"]
    s = r["sweep"]
    out = ["### Rate (Fig. 10's rolls)", "",
           f"Roll at {len(s['rates'])} rates from {s['rates'][0]:.0f} to {s['rates'][-1]:.0f} °/s, "
           f"{len(s['seeds'])} panoramas per scene. Per scene and estimate: the median estimate / truth and the median "
           f"absolute relative error over {lo:.0f}–{hi:.0f} °/s, the share of those trials with a valid rate, the share "
           f"of trials at ≥ {r['fast_dps']:.0f} °/s whose rate is withheld; *monotone to*: the rate up to which the "
           "reported rate rises with the truth, each reading above every reading at a lower rate (the worst panorama; a "
           "withheld reading does not break it); *unflagged beyond*: readings past that point that are not withheld "
           "(a slower rotation could give them); *withheld from*: the rate from which on every panorama's rate is "
           "withheld.", "",
           "| scene | estimate | estimate / truth | median abs. error | rate valid | withheld at ≥ "
           f"{r['fast_dps']:.0f} °/s | monotone to | unflagged beyond | withheld from |",
           "|---|---|---|---|---|---|---|---|---|"]
    labels = {"paper-1": "paper's, one camera", "paper-2": "paper's, two cameras", "gradient-1": "gradient, one camera",
              "gradient-2": "gradient, two cameras"}
    comp = r["comparison"]
    for sc in r["scenes"]:
        for key, c in comp.items():
            v = c["scenes"][sc]
            err = f"{_f(100 * v['median_abs_rel_error'], '{:.0f}')} %"
            mono = f"{v['monotone_to_dps']:.0f} °/s"
            out.append(f"| {sc} | {labels.get(key, key)} | {_f(v['median_ratio'])} | "
                       f"{err if v['meets_error'] else err + ' (missed)'} | {_f(100 * v['rate_valid'], '{:.0f}')} % | "
                       f"{_f(100 * v['flagged_fast'], '{:.0f}')} % | {mono if v['meets_monotone'] else mono + ' (missed)'} | "
                       f"{v['unflagged_beyond']} | {_f(v['flagged_from_dps'], '{:.0f} °/s')} |")
    og = r.get("gradient_overall")
    if og:
        o = r["overall"]
        out += ["", f"Over all scenes and {lo:.0f}–{hi:.0f} °/s, one camera: the gradient estimator's median absolute "
                f"error {_f(100 * og['median_abs_rel_error'], '{:.0f}')} % (90th percentile "
                f"{_f(100 * og['p90_abs_rel_error'], '{:.0f}')} %, {og['estimates']} estimates), the paper's "
                f"{_f(100 * o['median_abs_rel_error'], '{:.0f}')} % ({_f(100 * o['p90_abs_rel_error'], '{:.0f}')} %)."]
        two = r.get("two_cameras_gradient", {}).get("fused")
        if two:
            out[-1] += (f" Two cameras, fused: {_f(100 * two['median_abs_rel_error'], '{:.0f}')} % "
                        f"({_f(100 * two['p90_abs_rel_error'], '{:.0f}')} %).")
    yaw = [v["gradient"]["abs_yaw_max_dps"] for v in r["scenes"].values()]
    if yaw:
        out += ["", f"The gradient fit also estimates the yaw (about the optical axis), which a roll leaves at 0: at most "
                f"{_f(max(yaw), '{:.1f}')} °/s in any trial's window median over {lo:.0f}–{hi:.0f} °/s."]
    out += ["", "![Fig. 10, the gradient estimator](fig10_rate_response_gradient.png)", ""]
    return out


def _axis_markdown(a: dict) -> list[str]:
    s = a["sweep"]
    out = ["## Rotation-axis accuracy (paper Table 1)", "",
           f"Axes {s['axes'][0]:+.0f}..{s['axes'][-1]:+.0f}° in {len(s['axes'])} steps, rates "
           f"{s['rates'][0]:.0f}..{s['rates'][-1]:.0f} °/s in {len(s['rates'])} steps, 1-s trials, median of the "
           "last 0.5 s. Contrast metrics of the sensor's own view of each scene (paper's definitions; C_RAPS is "
           "our reading of them, see `sensor_core/experiments/tasks.py`), paper's values in brackets. "
           "*Raw* is the uncalibrated zero-crossing, which is what the paper reports.", "",
           "| scene | kind | C_RMS | C_MAD | C_RAPS | RMSD raw | RMSD calibrated, float | fixed point | paper | goal | worst trial (float) | other panoramas (float) |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in a["table"]:
        pc = r["paper_contrast"]
        w = r["float"]["worst"]
        verdict = "met" if r["meets_goal"] else "**missed**"
        out.append(f"| {r['scene']} | {r['kind']} | {r['C_RMS']:.2f} ({pc[0]}) | {r['C_MAD']:.2f} ({pc[1]}) | "
                   f"{r['C_RAPS']:.3f} ({pc[2]}) | {_f(r['float']['raw_rmsd_deg'])}° | **{_f(r['float']['rmsd_deg'])}°** | "
                   f"{_f(r['fixed']['rmsd_deg'])}° | {r['paper_rmsd_deg']:.2f}° | ≤ {r['goal_deg']:.1f}° {verdict} | "
                   f"{w['axis']:+.0f}° at {w['rate']:.0f} °/s: {_f(w['abs_error_deg'], '{:.1f}°')} | "
                   + (", ".join(f"seed {k}: {_f(v)}°" for k, v in r["other_seeds"].items()) or "–") + " |")
    out += ["", "Against the paper (calibrated, float): " + "; ".join(
        f"{r['scene']} {r['paper_rmsd_deg'] / r['float']['rmsd_deg']:.1f}× smaller" for r in a["table"]
        if math.isfinite(r["float"]["rmsd_deg"]) and r["float"]["rmsd_deg"] > 0) + ".", ""]
    out += _two_camera_axis_markdown(a)
    out += ["![Fig. 9](fig9_axis_vs_rate.png)", "",
        "### What the calibration, the coupling and the noise change", "",
        f"Coarser grid: axes {s['effect_axes'][0]:+.0f}..{s['effect_axes'][-1]:+.0f}°, rates {s['effect_rates'][0]:.0f}..{s['effect_rates'][-1]:.0f} °/s in "
        f"{len(s['effect_rates'])} steps. Each cell: RMSD of the raw crossing / of the calibrated axis. The "
        "shipped calibration was built for the shipped coupling, so for the other matrices the second figure "
        "is not like for like; the rows *recalibrated* give each matrix its own crossing → axis table from the "
        "calibration generators alone (" + ", ".join(s["cal_scenes"]) + f"; seeds {s['cal_seeds']}; the strict set "
        "of `scripts/make_calibration.py`).", "",
        "| variant | " + " | ".join(a["sweep"]["scenes"]) + " |", "|---|" + "---|" * len(a["sweep"]["scenes"])]
    names = {"coupling-shipped": "coupling shipped (g_gap 0.5, g_inh 0.25)", "coupling-uncoupled": "uncoupled (W = I)",
             "coupling-strong": "strong (g_gap 2, g_inh 0.5)", "noise-1": "camera noise ×1 (paper's 2.2 %)",
             "noise-0": "no camera noise", "noise-4": "camera noise ×4",
             "negative-rates": "negative rates (−30..−100 °/s)"}
    for key, per in a["effects"].items():
        if key == "noise-1":
            continue              # the same trials as coupling-shipped
        out.append(f"| {names.get(key, key)} | " + " | ".join(
            f"{_f(v['raw_rmsd_deg'])} / {_f(v['rmsd_deg'])}" for v in per.values()) + " |")
    for c, per in a.get("recalibrated", {}).items():
        out.append(f"| {names.get(f'coupling-{c}', c)}, recalibrated | " + " | ".join(f"{_f(v)}" for v in per.values()) + " |")
    if a.get("controls"):
        out += ["", "Controls: a naturalistic scene with the one feature that limits it removed, the rest of the "
                "panorama identical (same grid, shipped coupling and calibration):", "",
                "| control | RMSD raw / calibrated | the scene itself |", "|---|---|---|"]
        for c, v in a["controls"].items():
            base = a["effects"]["coupling-shipped"].get(v["base"])
            out.append(f"| {c} | {_f(v['raw_rmsd_deg'])} / {_f(v['rmsd_deg'])} | "
                       + (f"{_f(base['raw_rmsd_deg'])} / {_f(base['rmsd_deg'])}" if base else "–") + " |")
    out += ["", "Illumination changes at t = 1 s during a 60 °/s rotation of 4 s, over scenes "
            + ", ".join(s["illumination_scenes"]) + " and axes " + ", ".join(f"{x:+.0f}°" for x in s["illumination_axes"])
            + ". Each cell: how far the median axis estimate in the window moves against the same rotation under "
            "constant light (median / largest over the trials), and the share of valid frames (constant light: "
            "in brackets).", "",
            "| change | 0.5 s before | 0.25 s after | 2.5–3 s after |", "|---|---|---|---|"]
    for ch, v in a["illumination"].items():
        out.append(_illumination_row(ch, v))
    out.append("")
    return out


def _illumination_row(change: str, windows: dict) -> str:
    """One illumination change's row: per window the axis shift (median / largest) and the valid share."""
    return f"| {change} | " + " | ".join(
        f"{_f(windows[w]['median_shift_deg'], '{:.1f}°')} / {_f(windows[w]['max_shift_deg'], '{:.1f}°')}, "
        f"{100 * windows[w]['valid_fraction']:.0f} % valid ({100 * windows[w]['constant_valid_fraction']:.0f} %)"
        for w in ("before", "transient", "after")) + " |"


RULE_NAMES = {"shipped": "fused, shipped (`fusion.fuse`)", "slope": "weights \\|slope\\|",
              "equal": "equal weights", "slope2": "weights slope²",
              "steepness": "weights \\|slope\\| / RMS (the profile's shape)",
              "steeper": "the steeper camera alone"}


def _two_camera_axis_markdown(a: dict) -> list[str]:
    """Table 1 with two cameras: camera 0, camera 1, fused, and every fusion rule."""
    rows = [r for r in a["table"] if "two_cameras" in r]
    if not rows:
        return []
    scenes = [r["scene"] for r in rows]
    two = {r["scene"]: r["two_cameras"] for r in rows}
    identical = all(t["camera0_identical_to_one_camera"] for t in two.values())
    rules = list(rows[0]["two_cameras"]["fused"])
    out = ["### Two cameras", "",
           "Camera 1 looks backward (docs/conventions.md section 9) and sees the other half of the same panorama; "
           "the rig (`sensor_core.simulator.SimulatedRig`) steps both cameras in lock-step, each with its own noise. "
           "Table 1's sweep, float arithmetic. Every frame the two cameras' estimates are fused into one body-frame "
           "estimate (`sensor_core.fusion.fuse`: the axes averaged as lines, weighted by the \\|slope\\| at each "
           "crossing; camera 1's rate negated), then the median over the window as for one camera. Camera 0 of the "
           "rig is the one-camera sensor: its trials are "
           + ("identical to Table 1's float trials, value for value." if identical
              else "**not identical** to Table 1's float trials (a bug: they should be).") + "", "",
           "| scene | camera 0 alone (Table 1) | camera 1 alone | fused | goal | fused better than camera 0 | "
           "mean error, camera 0 / camera 1 | correlation of their errors | \\|slope\\| camera 1 / camera 0 (median) |",
           "|---|---|---|---|---|---|---|---|---|"]
    for sc in scenes:
        t, goal = two[sc], a["goal_deg"][sc]
        out.append(f"| {sc} | {_f(t['camera0']['rmsd_deg'])}° | {_f(t['camera1']['rmsd_deg'])}° | "
                   f"**{_f(t['fused']['shipped']['rmsd_deg'])}°** | ≤ {goal:.1f}° {'met' if t['meets_goal'] else '**missed**'} | "
                   f"{_f(100 * t['fused_better_than_camera0'], '{:.0f}')} % of trials | "
                   f"{_f(t['camera0']['mean_error_deg'], '{:+.1f}')}° / {_f(t['camera1']['mean_error_deg'], '{:+.1f}')}° | "
                   f"{_f(t['error_correlation'], '{:+.2f}')} | {_f(t['slope_ratio_1_to_0'])} |")
    out += ["", "Fusion rules, each using only what the ARM has of each camera (its axis, rate, slope, flags and axon "
            "values), on the same trials (RMSD; `sensor_core.trials.FUSION_RULES`):", "",
            "| rule | " + " | ".join(scenes) + " |", "|---|" + "---|" * len(scenes)]
    for rule in rules:
        out.append(f"| {RULE_NAMES.get(rule, rule)} | " + " | ".join(
            f"{_f(two[sc]['fused'][rule]['rmsd_deg'])}°" for sc in scenes) + " |")
    others = [(sc, seed, t) for sc in scenes for seed, t in two[sc].get("other_seeds", {}).items()]
    if others:
        s = a["sweep"]
        out += ["", f"The same on the other panoramas of each scene (seeds {', '.join(str(x) for x in s['other_seeds'])}; "
                f"the coarser grid: axes {s['effect_axes'][0]:+.0f}..{s['effect_axes'][-1]:+.0f}°, rates "
                + "/".join(f"{x:.0f}" for x in s["effect_rates"]) + " °/s), so that no rule is judged on seed 0 alone:", "",
                "| scene, seed | camera 0 alone | camera 1 alone | " + " | ".join(RULE_NAMES.get(x, x) for x in rules) + " |",
                "|---|---|---|" + "---|" * len(rules)]
        for sc, seed, t in others:
            out.append(f"| {sc}, {seed} | {_f(t['camera0']['rmsd_deg'])}° | {_f(t['camera1']['rmsd_deg'])}° | "
                       + " | ".join(f"{_f(t['fused'][x]['rmsd_deg'])}°" for x in rules) + " |")
    everything = [two[sc] for sc in scenes] + [t for _, _, t in others]
    mean = {x: float(np.mean([t["fused"][x]["rmsd_deg"] for t in everything])) for x in rules}
    if "equal" in rules and "shipped" in rules:
        wins = sum(t["fused"]["equal"]["rmsd_deg"] < t["fused"]["shipped"]["rmsd_deg"] - 0.005 for t in everything)
        losses = sum(t["fused"]["equal"]["rmsd_deg"] > t["fused"]["shipped"]["rmsd_deg"] + 0.005 for t in everything)
        out += ["", f"Over these {len(everything)} panoramas the mean RMSD of each rule is "
                + ", ".join(f"{RULE_NAMES.get(x, x)} {mean[x]:.2f}°" for x in rules)
                + f"; equal weights beat the shipped weights on {wins} and lose on {losses} (by more than 0.005°)."]
    out += ["", _two_camera_reading(two, scenes, everything), ""]
    return out


def _two_camera_reading(two: dict, scenes: list[str], everything: list[dict]) -> str:
    """Our reading of the two-camera tables, each claim said only where the numbers above bear it out."""
    def rm(t, who):
        return t[who]["rmsd_deg"] if who.startswith("camera") else t["fused"][who]["rmsd_deg"]

    def change(sc):
        t = two[sc]
        return f"{_f(rm(t, 'camera0'))}° → {_f(rm(t, 'shipped'))}°"

    helped = [sc for sc in scenes if rm(two[sc], "shipped") < rm(two[sc], "camera0")]
    hurt = [sc for sc in scenes if sc not in helped]
    text = ["Fusing lowers the RMSD below camera 0's alone on "
            + (", ".join(f"{sc} ({change(sc)})" for sc in helped) or "no scene")
            + (f" and raises it on {', '.join(f'{sc} ({change(sc)})' for sc in hurt)}" if hurt else "") + ".",
            "Our reading: the fused axis is an average of the two cameras' axes, so it gains as much as their errors "
            "differ; and what limits one camera is the scene, not noise (the noise rows below), so the gain depends "
            "on how the two halves of a panorama pull the crossing."]
    t = two.get("D")
    if t and t["camera0"]["mean_error_deg"] * t["camera1"]["mean_error_deg"] < 0:
        text.append(f"On D the rotation tilts the horizon, and the almost textureless sky fills one side of camera 0's "
                    f"view and the other side of camera 1's (it looks backward: its left is the body's right), so the "
                    f"two crossings slide towards opposite sides (mean errors {_f(t['camera0']['mean_error_deg'], '{:+.1f}')}° "
                    f"and {_f(t['camera1']['mean_error_deg'], '{:+.1f}')}°) and cancel in the average ({change('D')}).")
    t = two.get("F")
    if t and math.isfinite(t["slope_ratio_1_to_0"]) and t["slope_ratio_1_to_0"] < 1:
        text.append(f"On F camera 0 sees most of the dense sector (body azimuths 0..120°) and camera 1 the calm "
                    f"landscape and the sector's edge; their errors are unrelated (r = {_f(t['error_correlation'], '{:+.2f}')}) "
                    f"and average down ({change('F')}), though camera 1's crossing is {_f(t['slope_ratio_1_to_0'])} times "
                    "as steep (median) and so gets less weight than camera 0's.")
    t = two.get("E")
    if t:
        text.append(f"On E both halves have trunks, and the errors they cause are partly shared "
                    f"(r = {_f(t['error_correlation'], '{:+.2f}')}): fusing gives {change('E')} (camera 1 alone "
                    f"{_f(rm(t, 'camera1'))}°)" + (", still over the 4° goal." if not t["meets_goal"] else "."))
    t = two.get("C")
    if t and t["error_correlation"] > 0.5 and t["camera0"]["scale_error"] < 0 and t["camera1"]["scale_error"] < 0:
        text.append(f"On C both cameras read the axis too close to 0 ({_f(-100 * t['camera0']['scale_error'], '{:.1f}')} % "
                    f"and {_f(-100 * t['camera1']['scale_error'], '{:.1f}')} % of the axis, a scale of the crossing → axis map "
                    f"that suits C's fine texture less well), an error both carry (r = {_f(t['error_correlation'], '{:+.2f}')}) "
                    "and that no average removes.")
    rules = list(everything[0]["fused"]) if everything else []
    if "equal" in rules and len(everything) > 1:
        diff = [rm(t, "shipped") - rm(t, "equal") for t in everything]
        mean = {x: float(np.mean([rm(t, x) for t in everything])) for x in rules}
        consistent = all(d >= -0.005 for d in diff) or all(d <= 0.005 for d in diff)
        text.append(f"Weighting by \\|slope\\| instead of equally changes the RMSD by {min(diff):+.2f}..{max(diff):+.2f}° "
                    "(negative: \\|slope\\| better) "
                    f"over the {len(everything)} panoramas (mean {mean['shipped']:.2f}° against {mean['equal']:.2f}°)"
                    + (", with no consistent sign" if not consistent else "")
                    + ": \\|slope\\| grows with the square of the contrast at a camera's crossing, which tells how much "
                    "texture the camera sees there, not how far the scene has pulled its crossing."
                    + (f" Taking the steeper camera alone ({mean['steeper']:.2f}°) throws away the averaging that does "
                       "the good." if "steeper" in mean else ""))
    return " ".join(text)


def _rate_markdown(r: dict) -> list[str]:
    lo, hi = r["error_range_dps"]
    out = ["## Rotation-rate response (paper Fig. 10)", "",
           f"Roll (axis 0°) at {len(r['sweep']['rates'])} rates from {r['sweep']['rates'][0]:.0f} to "
           f"{r['sweep']['rates'][-1]:.0f} °/s, {len(r['sweep']['seeds'])} panoramas per scene (paper: n = "
           f"{r['paper']['trials']} trials). Peak: a parabola in log rate through each trial's largest |slope|; "
           f"paper: peaks between {r['paper']['peak_range_dps'][0]:.0f} and {r['paper']['peak_range_dps'][1]:.0f} °/s.", "",
           f"| scene | peak, median (range) | estimate / truth over {lo:.0f}..{hi:.0f} °/s, median | median abs. error | rate valid | rate withheld (flagged) at ≥ {r['fast_dps']:.0f} °/s |",
           "|---|---|---|---|---|---|"]
    for sc, v in r["scenes"].items():
        out.append(f"| {sc} | {_f(v['peak_dps'], '{:.0f}')} °/s ({_f(v['peak_range_dps'][0], '{:.0f}')}–"
                   f"{_f(v['peak_range_dps'][1], '{:.0f}')}) | {_f(v['median_ratio'])} | "
                   f"{_f(100 * v['median_abs_rel_error'], '{:.0f}')} % | {100 * v['rate_valid']:.0f} % | "
                   f"{_f(100 * v['flagged_fast'], '{:.0f}')} % of trials |")
    o = r["overall"]
    out += ["", f"Over all scenes and {lo:.0f}..{hi:.0f} °/s the rate estimate's median absolute error is "
            f"{100 * o['median_abs_rel_error']:.0f} % (90th percentile {100 * o['p90_abs_rel_error']:.0f} %, "
            f"{o['estimates']} estimates).", ""]
    two = r.get("two_cameras", {})
    if two:
        scenes = list(r["scenes"])
        out += ["Two cameras (the same rolls on the rig; body-frame rates; camera 0 alone is the one-camera trial): "
                f"per scene, the median estimate / truth and median absolute error over {lo:.0f}..{hi:.0f} °/s, and "
                f"the share of trials at ≥ {r['fast_dps']:.0f} °/s whose rate is withheld as saturated; last column, "
                "all scenes (median absolute error, 90th percentile).", "",
                "| estimate | " + " | ".join(scenes) + " | all scenes |", "|---|" + "---|" * (len(scenes) + 1)]
        for name, o2 in two.items():
            label = {"camera0": "camera 0 alone", "camera1": "camera 1 alone"}.get(name) or RULE_NAMES.get(
                name.removeprefix("fused-"), name)
            out.append(f"| {label} | " + " | ".join(
                f"{_f(v['median_ratio'])}, {_f(100 * v['median_abs_rel_error'], '{:.0f}')} %, "
                f"{_f(100 * v['flagged_fast'], '{:.0f}')} %"
                for v in (r["scenes"][sc]["two_cameras"][name] for sc in scenes))
                + f" | {_f(100 * o2['median_abs_rel_error'], '{:.0f}')} % ({_f(100 * o2['p90_abs_rel_error'], '{:.0f}')} %) |")
        out += ["", "Our reading: both cameras read the rate off the slope, which grows with the square of the contrast "
                "each one sees, so the fused rate is an average of two contrast-scaled rates: it lies between the "
                "cameras' and is no less crude. In a frame where either camera judges its profile saturated the fused "
                "rate is withheld (`fusion.fuse`).", ""]
    out += ["![Fig. 10](fig10_rate_response.png)", ""]
    return out


# --------------------------------------------------------------------------------------------
# flight: translation, flicker, noise, lens, blur (sensor_core.experiments.flight)

FLIGHT_NAMES = ("translation", "flicker", "noise", "lens", "blur")
_EST_LABEL = {("gradient", "one"): "gradient, camera 0", ("gradient", "fused"): "gradient, two cameras fused",
              ("paper", "one"): "paper's, camera 0", ("paper", "fused"): "paper's, two cameras fused"}
_EST_STYLE = {("gradient", "one"): ("C0", "-"), ("gradient", "fused"): ("C0", "--"),
              ("paper", "one"): ("C3", "-"), ("paper", "fused"): ("C3", "--")}


def _split_key(key: str) -> tuple[str, str, str]:
    label, world, scene = key.split("|")
    return label, world, scene


def translation_figure(summary: dict, path: Path) -> None:
    """Axis RMSD and the rate's median error against v/D, per world and direction, both estimators."""
    plt = _pyplot()
    s = summary["sweep"]
    worlds, scenes, directions = s["worlds"], s["scenes"], s["directions"]
    v_d = [0.0] + list(s["v_over_d"])
    fig, axes = plt.subplots(3, len(worlds), figsize=(5.5 * len(worlds), 10.5), squeeze=False)
    markers = {"forward": "o", "sideways": "s", "vertical": "^"}

    def finite(values):
        a = np.asarray(values, dtype=np.float64)
        return a[np.isfinite(a)]
    for col, world in enumerate(worlds):
        for d in directions:
            for (est, cams), (colour, ls) in _EST_STYLE.items():
                rmsd, err, flagged = [], [], []
                for v in v_d:
                    label = "none 0" if v == 0 else f"{d} {v:g}"
                    rows = [summary["table"][f"{label}|{world}|{sc}"][est][cams] for sc in scenes]
                    a, e = finite([r["axis_rmsd_deg"] ** 2 for r in rows]), finite([r["rate_median_error"] for r in rows])
                    rmsd.append(float(np.sqrt(np.mean(a))) if a.size else math.nan)     # a gap: every frame withheld
                    err.append(100 * float(np.median(e)) if e.size else math.nan)
                    flagged.append(100 * float(np.mean([r["flagged_fraction"] for r in rows])))
                kw = dict(color=colour, ls=ls, marker=markers[d], ms=4,
                          label=f"{_EST_LABEL[(est, cams)]}, {d}" if col == 0 else None)
                axes[0][col].plot(v_d, rmsd, **kw)
                axes[1][col].plot(v_d, err, **kw)
                axes[2][col].plot(v_d, flagged, **kw)
        axes[0][col].set(title=f"{world} (scenes {', '.join(scenes)})", ylabel="axis RMSD (°)", yscale="log")
        axes[1][col].set(ylabel="rate: median |error| (%)", yscale="log")
        axes[2][col].set(xlabel="v/D (rad/s)", ylabel="frames flagged (%)", ylim=(-5, 105))
        for ax in axes[:, col]:
            ax.grid(alpha=0.3, which="both")
    axes[0][0].legend(fontsize=6, ncol=2)
    fig.suptitle("Rotation under translation: Table 1's rotations while flying (solid: camera 0, dashed: fused)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def conditions_figure(summary: dict, path: Path) -> None:
    """Per condition of a camera experiment: axis RMSD, the rate's median error and the flagged share."""
    plt = _pyplot()
    conditions = summary["conditions"]
    scenes = summary["sweep"]["scenes"]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    width = 0.8 / len(_EST_STYLE)
    x = np.arange(len(conditions))
    for k, ((est, cams), (colour, ls)) in enumerate(_EST_STYLE.items()):
        for ax, metric, scale in ((axes[0], "axis_rmsd_deg", 1.0), (axes[1], "rate_median_error", 100.0),
                                  (axes[2], "flagged_fraction", 100.0)):
            values = []
            for c in conditions:
                rows = [summary["table"][f"{c}|panorama|{sc}"][est][cams][metric] for sc in scenes]
                values.append(scale * float(np.nanmean(rows)))
            ax.bar(x + (k - 1.5) * width, values, width, color=colour, alpha=1.0 if cams == "one" else 0.5,
                   hatch="" if cams == "one" else "//", label=_EST_LABEL[(est, cams)])
    for ax, label in zip(axes, ("axis RMSD (°)", "rate: median |error| (%)", "frames flagged (%)")):
        ax.set_xticks(x, conditions, rotation=30, ha="right", fontsize=7)
        ax.set(ylabel=label)
        ax.grid(alpha=0.3, axis="y")
    axes[0].legend(fontsize=6)
    fig.suptitle(f"{summary.get('title', '')} (scenes {', '.join(scenes)}, panorama world)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _condition_figure(title: str):
    def draw_one(summary: dict, path: Path) -> None:
        conditions_figure({**summary, "title": title}, path)
    return draw_one


FIGURES.update({"translation": ["fig_translation.png"], "flicker": ["fig_flicker.png"], "noise": ["fig_noise.png"],
                "lens": ["fig_lens.png"], "blur": ["fig_blur.png"]})
FIGURES["alignment"] = []                   # a table only
DRAW["alignment"] = []
DRAW.update({"translation": [translation_figure], "flicker": [_condition_figure("Mains flicker")],
             "noise": [_condition_figure("Light level, the sensor's noise")],
             "lens": [_condition_figure("The true lens against the nominal templates")],
             "blur": [_condition_figure("Motion blur over the 2.85 ms exposure")]})


def _cell(x: dict) -> str:
    return f"{_f(x['axis_rmsd_deg'])}° / {_f(100 * x['rate_median_error'], '{:.1f}')} % / " \
           f"{_f(100 * x['flagged_fraction'], '{:.0f}')} %"


def _flight_rows(summary: dict, label_name: str) -> list[str]:
    out = [f"| {label_name} | world | scene | " + " | ".join(_EST_LABEL[k] for k in _EST_STYLE) + " |",
           "|---|---|---|" + "---|" * len(_EST_STYLE)]
    for key, t in summary["table"].items():
        label, world, scene = _split_key(key)
        if not t["gradient"]["one"]["trials"]:
            continue
        out.append(f"| {label} | {world} | {scene} | " + " | ".join(_cell(t[e][c]) for e, c in _EST_STYLE) + " |")
    return out


def _phantom_rows(summary: dict) -> list[str]:
    out = ["| flight | world | scene | v/D measured | " + " | ".join(_EST_LABEL[k] for k in _EST_STYLE) + " |",
           "|---|---|---|---|" + "---|" * len(_EST_STYLE)]
    for key, t in summary["table"].items():
        label, world, scene = _split_key(key)
        g = t["gradient"]["one"]
        if not g["phantom_trials"]:
            continue
        cells = []
        for e, c in _EST_STYLE:
            x = t[e][c]
            cells.append(f"{_f(x['phantom_dps'], '{:.1f}')} °/s, {_f(100 * x['phantom_unflagged_fraction'], '{:.0f}')} % "
                         "unflagged")
        out.append(f"| {label} | {world} | {scene} | {_f(t['v_over_d'])} rad/s | " + " | ".join(cells) + " |")
    return out


#: measured before this release with an offline renderer that painted the scene's panorama on a
#: sphere of radius R around a moving camera (translation, v/R) or perturbed the lens, seed 1234;
#: (experiment, condition, world, scene, axis, rate, estimator|cameras): what it printed
EARLIER = (
    ("translation", "vertical 0.25", "room", "B", 45.0, 100.0, "gradient|one", "−5.01° / −7.4 %"),
    ("translation", "vertical 0.25", "room", "E", 45.0, 100.0, "gradient|one", "−5.68° / −8.6 %"),
    ("translation", "vertical 0.5", "room", "B", 45.0, 100.0, "gradient|one", "−11.52° / −15.4 %"),
    ("translation", "vertical 0.5", "room", "E", 45.0, 100.0, "gradient|one", "−12.98° / −15.9 %"),
    ("translation", "vertical 1", "room", "B", 45.0, 100.0, "gradient|one", "−33.58° / −32.2 %"),
    ("translation", "vertical 1", "room", "E", 45.0, 100.0, "gradient|one", "−35.79° / −24.9 %"),
    ("translation", "forward 1", "room", "B", 45.0, 100.0, "gradient|one", "−2.02° / −2.1 %"),
    ("translation", "forward 1", "room", "E", 45.0, 100.0, "gradient|one", "−2.34° / −6.0 %"),
    ("translation", "sideways 1", "room", "B", 45.0, 100.0, "gradient|one", "+0.88° / −4.2 %"),
    ("translation", "sideways 1", "room", "E", 45.0, 100.0, "gradient|one", "+6.05° / −0.8 %"),
    ("translation", "vertical 0.5", "room", "B", 0.0, 0.0, "gradient|one", "21.8 °/s, 100 % valid"),
    ("translation", "vertical 0.5", "room", "E", 0.0, 0.0, "gradient|one", "13.8 °/s, 100 % valid"),
    ("translation", "vertical 0.5", "room", "B", 45.0, 100.0, "gradient|fused", "+0.18° / +1.7 %"),
    ("translation", "vertical 0.5", "room", "E", 45.0, 100.0, "gradient|fused", "−4.05° / −0.2 %"),
    ("translation", "vertical 1", "room", "B", 45.0, 100.0, "gradient|fused", "+0.44° / +1.5 %"),
    ("translation", "vertical 1", "room", "E", 45.0, 100.0, "gradient|fused", "−10.18° / +1.1 %"),
    ("flicker", "100 Hz 20 %", "panorama", "E", 45.0, 30.0, "gradient|one", "+9.56° / +21 %, 29 % valid"),
    ("flicker", "100 Hz 20 %", "panorama", "B", 45.0, 100.0, "gradient|one", "within 0.5 % of steady light"),
    ("noise", "fixed x4", "panorama", "B", 45.0, 100.0, "gradient|one", "rate −5.9 %"),
    ("noise", "fixed x4", "panorama", "E", 45.0, 100.0, "gradient|one", "rate −32.0 %"),
    ("lens", "focal x1.02", "panorama", "B", 45.0, 100.0, "gradient|one", "−0.63° / −1.1 %"),
    ("lens", "focal x1.02", "panorama", "E", 45.0, 100.0, "gradient|one", "−0.70° / −2.5 %"),
    ("lens", "focal x0.98", "panorama", "B", 45.0, 100.0, "gradient|one", "+0.86° / +1.3 %"),
    ("lens", "focal x0.98", "panorama", "E", 45.0, 100.0, "gradient|one", "+0.89° / −0.8 %"),
    ("lens", "centre u+1 px", "panorama", "B", 45.0, 100.0, "gradient|one", "+0.78°"),
    ("lens", "centre u+1 px", "panorama", "E", 45.0, 100.0, "gradient|one", "+0.76°"),
)

EARLIER_DIFFERENCES = (
    "- **Climbing.** The sign and the order of the bias are reproduced; ours is 60–90 % of the earlier one. The "
    "earlier renderer put every surface at one depth R and gave v/R; our room is a 5 × 4 × 2.8 m box whose floor, "
    "ceiling and walls lie at different depths, and v/D uses the median depth camera 0 sees, so one v/D is not one "
    "flow field in both. Scene E's phantom rotation is larger here (24 against 13.8 °/s), not explained: the room's "
    "surfaces carry tiles of E's equatorial band (foliage and trunks) where the sphere carried the whole panorama, "
    "so the texture's weight over the view differs; we did not trace it further.",
    "- **Forward and sideways at 1 rad/s.** These differ, sideways even in sign (B +0.9° earlier, −2.7° here; E "
    "+6.1° and −10.9°). Under a climb the flow's bias follows the mean inverse depth; forward and sideways it "
    "follows how the depth varies across the view, which a sphere does not do at all and a box does, wall by wall. "
    "Our reading, not measured further.",
    "- **Two cameras under a climb.** The fused fit cancels most of the bias in both. Earlier, E kept −4° and −10° "
    "where its two hemispheres differ in texture; in our room the two cameras see walls textured alike, and E keeps "
    "1–3°, B 1–2°.",
    "- **Flicker.** Ours is about three quarters of the earlier error, with the same share of valid frames: the "
    "flicker is averaged over the 2.85 ms exposure here (its depth ×0.87 at 100 Hz), the earlier one was "
    "instantaneous, and the error grows faster than the depth (earlier: 20 % gave −1.4° on the unflagged frames, "
    "50 % gave −7.7°).",
    "- **Noise ×4.** B agrees; E reads −24 % here against −32 %. The earlier trial started the automatic gain at 1, "
    "ours starts it where it settles in that light: 0.99 for B but 1.22 for E, whose mean pixel is 105 DN. The fixed "
    "model adds its noise after the gain, so E's images carry 1/1.22 of the relative noise, and the bias, which "
    "grows with the noise's variance, about 0.67 of it (−32 % × 0.67 = −21 %).",
    "- **The lens.** Same signs, ours 80–90 % of the earlier errors. A 1 px shift in v leaves the axis where it was "
    "in both (earlier it moved the yaw by 1.0–1.5 °/s; these tables do not report the yaw).",
)


def _earlier_value(trial: dict | None, key: str) -> str:
    if trial is None:
        return "–"
    e = trial[key]
    if trial["rate"] == 0.0:
        text = f"{_f(e['rate_dps'], '{:+.1f}')} °/s, {100 * e['rate_valid_fraction']:.0f} % valid"
    else:
        text = (f"{_f(e['axis_error_deg'], '{:+.2f}')}° / {_f(100 * e['rate_error'], '{:+.1f}')} %, "
                f"{100 * e['valid_fraction']:.0f} % valid")
    return text.replace("-", "−")


def _earlier_markdown(summaries: dict) -> list[str]:
    """The single trials measured before this release, beside the same trials of ours."""
    rows = [r for r in EARLIER if r[0] in summaries]
    if not rows:
        return []
    index = {(name, t["condition"], t["world"], t["scene"], t["axis"], t["rate"]): t
             for name in {r[0] for r in rows} for t in summaries[name].get("trials", [])}
    out = ["### Against the measurements made before this release", "",
           "Before the simulator could fly, these errors were measured with an offline renderer that painted the "
           "scene's panorama on a sphere of radius R around a moving camera (v/R for v/D), or that perturbed the "
           "lens, on panoramas of seed 1234; ours are the same conditions in the experiments above (seed 0). "
           "Signed: axis error (estimate − truth) / the rate's relative error; without rotation, the rotation "
           "reported.", "",
           "| experiment | condition | world | scene | rotation | estimate | earlier | ours |", "|---|---|---|---|---|---|---|---|"]
    for name, cond, world, scene, axis, rate, key, earlier in rows:
        trial = index.get((name, cond, world, scene, axis, rate))
        rotation = "none" if rate == 0.0 else f"{axis:+g}°, {rate:g} °/s"
        est, cams = key.split("|")
        out.append(f"| {name} | {cond} | {world} | {scene} | {rotation} | {est}, "
                   f"{'camera 0' if cams == 'one' else 'fused'} | {earlier} | {_earlier_value(trial, key)} |")
    return out + ["", "Where they differ:", "", *EARLIER_DIFFERENCES, ""]


def _flight_markdown(summaries: dict) -> list[str]:
    if not any(n in summaries for n in FLIGHT_NAMES):
        return []
    out = ["## Flight: translation, light, the lens and blur", "",
           "Off the gimbal (`sensor_core.experiments.flight`): every trial is a 0.6-s constant rotation while the "
           "vehicle flies at a constant body velocity through a world with depth (docs/conventions.md section 14), "
           "with two cameras; camera 0 alone is the one-camera sensor, bit for bit. The camera passes the world's "
           "flight-volume centre in the middle of the window (the last 0.3 s). v/D is the speed over the median "
           "depth of the surfaces camera 0 sees there. Each cell: axis RMSD / the rate's median |relative error| / "
           "the share of the window's frames flagged (axis not valid), over the rotating trials (Table 1's axes "
           "−60..60° in 30° steps at 30, 60 and 100 °/s for translation; −45, 0, 45° at 30 and 100 °/s for the "
           "camera's conditions). The paper's estimator models none of these conditions; the gradient estimator "
           "takes a brightness change per frame and the camera's noise out of its fit, and withholds a reading "
           "that translation moves beyond its accuracy (\"translation dominant\", docs/conventions.md section 13).",
           ""]
    if "translation" in summaries:
        t = summaries["translation"]
        out += ["### Translation", "",
                "Forward (body x), sideways (body y) and vertical (climbing, body −z) flight at v/D "
                f"{', '.join(f'{v:g}' for v in t['sweep']['v_over_d'])} rad/s, and none (the worlds' rotation-only "
                "baseline).", ""]
        out += _flight_rows(t, "flight, v/D (rad/s)")
        out += ["", "Pure translation (no rotation): the rotation each estimator reports where there is none "
                "(median |rate| of the unflagged readings) and the share of frames that report one.", ""]
        out += _phantom_rows(t)
        out += ["", "![Translation](fig_translation.png)", ""]
    for name, title, what in (
            ("flicker", "Mains flicker", "Light flickering at 100 or 120 Hz (lights on 50 or 60 Hz mains) with the "
             "depth given, averaged over the 2.85 ms exposure, in the panorama world."),
            ("noise", "Light level and the sensor's noise", "The sensor noise model (shot and read noise through the "
             "gain, docs/conventions.md section 14.5) at light ×1 to ×0.1, the automatic gain started where it "
             "settles; beside the fixed 2.2 % model at ×1. At ×0.1 the gain reaches its limit (8)."),
            ("lens", "The lens", "The true lens's angle per pixel ×0.98 and ×1.02, its centre 1 px off in u and v; "
             "the pipeline's templates and the calibration keep the nominal lens."),
            ("blur", "Motion blur", "Each frame rendered as the mean of the poses across its exposure (2.85 ms), "
             "rotations at 100, 300 and 800 °/s about axes 0 and 45°.")):
        if name not in summaries:
            continue
        out += [f"### {title}", "", what, ""]
        out += _flight_rows(summaries[name], "condition")
        out += ["", f"![{title}](fig_{name}.png)", ""]
    return out + _earlier_markdown(summaries)


def _alignment_markdown(summaries: dict) -> list[str]:
    if "alignment" not in summaries:
        return []
    a = summaries["alignment"]
    scenes = a["sweep"]["scenes"]
    out = ["### The lens, aligned against the gyro", "",
           "With a flight controller connected, the station learns the camera's alignment online: a 2 × 2 map of "
           "the equatorial rotation onto the gyro's (docs/conventions.md section 14.7). Each trial "
           "(`sensor_core.experiments.alignment`): the camera turns at 100 °/s about the axes −60..60° in 30° steps, "
           "1.2 s each, while the alignment learns from the valid estimates against the true body rate (a perfect "
           "gyro); then about the held-out axes −45, −15, 15 and 45° with the alignment frozen. The first 0.4 s "
           "after each change of axis are left out. Each cell: the held-out axis RMS without the gyro → aligned; "
           "the alignment's turn.", "",
           "| true lens | " + " | ".join(f"gradient, {s}" for s in scenes) + " | "
           + " | ".join(f"paper, {s}" for s in scenes) + " |",
           "|---|" + "---|" * (2 * len(scenes))]
    for label, by_scene in a["table"].items():
        cells = []
        for est in ("gradient", "paper"):
            for scene in scenes:
                r = by_scene[scene][est]
                cells.append(f"{_f(r['without']['rms_deg'])}° → {_f(r['aligned']['rms_deg'])}° "
                             f"({_f(r['axis_offset_deg'], '{:+.2f}')}°)")
        out.append(f"| {label} | " + " | ".join(cells) + " |")
    rate = [abs(by_scene[s]["gradient"][k]["rate_median_error"]) for by_scene in a["table"].values() for s in scenes
            for k in ("without", "aligned")]
    out += ["", f"Goal: the gradient estimator's axis within {a['goal_deg']:g}° after the alignment, for a lens "
            f"±2 % and ±1 px: the worst held-out RMS is {_f(a['gradient_worst_aligned_rms_deg'])}°, "
            f"**{'met' if a['meets_goal'] else 'missed'}**; without the gyro it is "
            f"{_f(a['gradient_worst_without_rms_deg'])}°. The gradient estimator's rate moves by at most "
            f"{100 * max(rate):.1f} % (median) in any row. The paper's estimator is not linear in the rotation (its "
            "rate follows the contrast and the detectors' velocity tuning), so a linear map learnt on it does not "
            "correct it.", ""]
    return out
