"""The unit of work of every experiment: a Task (kind + parameters) and the pure function that
computes it.

A task is small, picklable and hashable, so any concurrent.futures.Executor (a process pool, a
dask.distributed cluster) can run it and its result can be cached under its parameters. Results
are plain JSON values (numbers, lists, dicts): they travel between processes and into the cache
unchanged. Nothing here does I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, is_dataclass

import numpy as np

from .. import geometry
from ..camera import CameraModel
from ..config import FPS, NOISE_FRACTION, PipelineConfig
from ..network import chain_coupling
from ..pipeline import Pipeline
from ..scenes import DriftingGrating, SquareStimulus, contrast_metrics
from ..simulator import ConstantRotation, SimulatedSensor, illumination_flicker, illumination_step
from ..optics import Lens
from ..simulator import CameraOptions
from ..trials import renderer_for, run_alignment_trial, run_flight_trial, run_rig_trial, run_trial

#: VS network variants the experiments compare (chain model of sensor_core.network, docs/conventions.md section 7)
COUPLINGS = {
    "shipped": None,                               # resources/coupling.json (g_gap 0.5, g_inh 0.25)
    "uncoupled": (0.0, 0.0),                       # W = identity: the raw dendritic profile
    "strong": (2.0, 0.5),                          # neighbours ~0.5 of self, as the paper's Fig. 2b
}

#: illumination changes during a rotation (SimulatedSensor's illumination profiles)
ILLUMINATION_T_S = 1.0                             # when the step happens / the flicker starts
ILLUMINATIONS = {
    "constant": ("step", 1.0),                     # the twin every change is compared with
    "dim x0.25": ("step", 0.25),
    "bright x4": ("step", 4.0),
    "flicker 20% 7 Hz": ("flicker", 0.2, 7.0),     # at the EMD's temporal-frequency optimum
}

#: the paper's receptive-field stimulus (4.2): a 5.7 deg square at 120 deg/s, 92 % Michelson
RF_SQUARE_DEG = 5.7
RF_SPEED_DPS = 120.0
RF_SETTLE_S = 0.3                                  # static square before each sweep: filters settle

#: C_RAPS band (paper 4.3): 0.0649..0.6486 cycles/deg, i.e. 0.05..0.5 cycles per sensor pixel
RAPS_BAND_CPD = (0.0649, 0.6486)
DEG_PER_PX = geometry.HALF_FOV_DEG / geometry.CIRCLE_RADIUS_PX


#: parameters left out of a task when they have their default value, so that adding a parameter
#: to a kind keeps the tasks (and cache keys) it had before: a one-camera trial is the trial it was
OMITTED_DEFAULTS = {"trial": {"cameras": 1},
                    "flight_trial": {"seed": 0, "cameras": 2, "arithmetic": "float", "noise_model": "fixed", "noise": 1.0,
                                     "light": 1.0, "flicker_hz": 100.0, "flicker_depth": 0.0, "blur": False,
                                     "focal_scale": 1.0, "centre_du": 0.0, "centre_dv": 0.0, "settled": False},
                    "alignment_trial": {"seed": 0, "focal_scale": 1.0, "centre_du": 0.0, "centre_dv": 0.0,
                                        "mount_turn_deg": 0.0}}


@dataclass(frozen=True, slots=True)
class Task:
    """One computation: `kind` names a function of this module, `params` its keyword arguments
    (sorted (name, value) pairs, so equal parameters give equal, hashable tasks)."""

    kind: str
    params: tuple

    @classmethod
    def make(cls, kind: str, **params) -> "Task":
        if kind not in KINDS:
            raise ValueError(f"unknown task kind {kind!r}")
        omit = OMITTED_DEFAULTS.get(kind, {})
        clean = {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in params.items()
                 if not (k in omit and v == omit[k])}
        return cls(kind, tuple(sorted(clean.items())))

    @property
    def args(self) -> dict:
        return dict(self.params)

    def describe(self) -> dict:
        return {"kind": self.kind, **self.args}


def run_task(task: Task) -> dict:
    """Compute one task (the function every executor runs)."""
    return KINDS[task.kind](**task.args)


# --------------------------------------------------------------------------------------------
# kinds


def _config(arithmetic: str, coupling: str) -> PipelineConfig:
    if coupling not in COUPLINGS:
        raise ValueError(f"unknown coupling {coupling!r}; choose from {', '.join(COUPLINGS)}")
    g = COUPLINGS[coupling]
    return PipelineConfig(arithmetic=arithmetic, coupling=None if g is None else chain_coupling(*g))


def trial(scene: str, axis: float, rate: float, seed: int = 0, arithmetic: str = "float",
          coupling: str = "shipped", noise: float = 1.0, cameras: int = 1) -> dict:
    """One 1-s constant rotation (sensor_core.trials.run_trial); noise scales the camera noise.

    Both estimators from the same frames: the named fields are the paper's estimate (VS
    zero-crossing and slope, sensor_core.trials.TrialResult), "gradient" holds this project's
    (sensor_core.trials.GradientTrialResult), whichever estimator the pipeline config chooses.

    cameras=2: the two-camera rig (sensor_core.trials.run_rig_trial). The result's axis_deg,
    rate_dps and valid_fraction are then the paper's fused body-frame estimate of the shipped rule
    (sensor_core.fusion.fuse) and "gradient" the gradient's fused estimate (egomotion.fuse_sums);
    "cameras" holds each camera's own one-camera result (camera 1 in its own frame: its rates are
    the negated body rates), "rules" the paper's fused estimate of every rule of
    sensor_core.trials.FUSION_RULES ("shipped" is fuse itself).
    """
    config = _config(arithmetic, coupling)
    if cameras == 1:
        r = run_trial(scene, axis, rate, seed=seed, config=config, noise_fraction=NOISE_FRACTION * noise)
        return _fields(r)
    rig = run_rig_trial(scene, axis, rate, cameras=cameras, seed=seed, config=config,
                        noise_fraction=NOISE_FRACTION * noise)
    rules = {name: _fields(f) for name, f in rig.fused.items()}
    return {"seed": rig.seed, "axis_true_deg": rig.axis_true_deg, "rate_true_dps": rig.rate_true_dps,
            **rules["shipped"], "gradient": _fields(rig.fused_gradient), "cameras": [_fields(c) for c in rig.cameras],
            "rules": rules}


def _fields(result) -> dict:
    """A result dataclass as a JSON dict (nested results as dicts), without the scene's name."""
    return {k: (_fields(v) if is_dataclass(v) else v)
            for k, v in ((k, getattr(result, k)) for k in result.__slots__) if k != "scene"}


def grating(wavelength: float, tf: float, seed: int = 0, contrast: float = 0.3,
            duration: float = 1.0) -> dict:
    """Response to a sine grating drifting downward at temporal frequency tf (paper 4.1).

    Mean dendritic response over the second half of the run (the filters settle in the first):
    VS7 as in the paper's Fig. 5, and the mean of VS1..VS10. Contrast 0.3 keeps the log stage
    nearly linear (at 0.9 its harmonics pull the optimum down to ~6.5 Hz).
    """
    stim = DriftingGrating(wavelength, contrast=contrast)
    cam = CameraModel(seed=seed)
    pipe = Pipeline()
    speed = tf * wavelength
    n = int(round(duration * FPS))
    vs7, vs_all = [], []
    for k in range(n):
        r = pipe.step(cam.expose(stim.render(speed * k / FPS)))
        if k >= n // 2:
            vs7.append(float(r.dendrites[6]))
            vs_all.append(float(r.dendrites[:geometry.N_VS].mean()))
    return {"vs7": float(np.mean(vs7)), "vs_mean": float(np.mean(vs_all)),
            "velocity_dps": speed}


def equisolid_bin(az_deg, el_deg, bins: int):
    """Index (row, col) of the equal-area (equisolid) bin of the frontal hemisphere holding each
    direction; -1 behind the camera. Row 0 is the top (elevation +90)."""
    d = geometry.direction(np.asarray(az_deg, float), np.asarray(el_deg, float))
    theta = np.arccos(np.clip(d[..., 0], -1.0, 1.0))
    rho = np.sin(theta / 2) / math.sin(math.pi / 4)          # 1 at 90 deg from the optical axis
    lateral = np.hypot(d[..., 1], d[..., 2])
    with np.errstate(invalid="ignore", divide="ignore"):
        x = np.where(lateral > 0, rho * d[..., 1] / lateral, 0.0)    # right
        y = np.where(lateral > 0, rho * d[..., 2] / lateral, 0.0)    # up
    col = np.clip(((x + 1) / 2 * bins).astype(int), 0, bins - 1)
    row = np.clip(((1 - y) / 2 * bins).astype(int), 0, bins - 1)
    front = theta <= math.pi / 2 + 1e-9
    return np.where(front, row, -1), np.where(front, col, -1)


def rf_sweep(orientation: str, line: float, direction: int, seed: int = 0, bins: int = 36) -> dict:
    """A small bright square sweeping one line of the frontal hemisphere (paper 4.2).

    orientation "v": along the meridian at azimuth `line` from elevation -90 to +90 (direction +1,
    upward) or back (-1); "h": along the parallel at elevation `line` from azimuth -90 to +90
    (+1, rightward) or back. Returns, per equisolid bin the square's centre passed through, the
    frame count and the summed dendritic (13) and axon (10) responses.
    """
    if orientation not in ("v", "h") or direction not in (1, -1):
        raise ValueError("rf_sweep needs orientation 'v' or 'h' and direction +1 or -1")
    stim = SquareStimulus(size_deg=RF_SQUARE_DEG)
    cam = CameraModel(seed=seed)
    pipe = Pipeline()
    span = 180.0
    n_move = int(round(span / RF_SPEED_DPS * FPS))
    n_settle = int(round(RF_SETTLE_S * FPS))
    step = RF_SPEED_DPS / FPS
    sums: dict[int, list] = {}
    for k in range(n_settle + n_move):
        s = -90.0 + max(0, k - n_settle) * step
        pos = s if direction == 1 else -s
        az, el = (line, pos) if orientation == "v" else (pos, line)
        r = pipe.step(cam.expose(stim.render(az, el)))
        if k < n_settle:
            continue
        row, col = equisolid_bin(az, el, bins)
        if row < 0:
            continue
        key = int(row) * bins + int(col)
        acc = sums.setdefault(key, [0, np.zeros(geometry.N_CELLS), np.zeros(geometry.N_VS)])
        acc[0] += 1
        acc[1] += r.dendrites
        acc[2] += r.axon
    return {"bins": bins,
            "cells": [[key, acc[0], acc[1].tolist(), acc[2].tolist()] for key, acc in sorted(sums.items())]}


def raps_contrast(image: np.ndarray, mask: np.ndarray, band_cpd=RAPS_BAND_CPD,
                  deg_per_px: float = DEG_PER_PX) -> float:
    """C_RAPS: square root of the image's power within the sensor's spatial coding band.

    Our reading of the paper (4.3), whose normalisation is not given: the image (0..1) minus its
    mean inside the mask, zero outside (so the circle's rim adds no edge); the 2-D power spectrum
    normalised by Parseval (summing all of it gives the variance); the power radially averaged in
    rings of 1/N cycles/pixel; C_RAPS = sqrt(mean ring power x number of rings in the band), which
    is the RMS of the band-passed image. The band 0.0649..0.6486 cycles/deg is 0.05..0.5 cycles
    per 0.77 deg sensor pixel, the paper's "up to the Nyquist limit".
    """
    img = np.asarray(image, dtype=np.float64)
    m = np.asarray(mask, dtype=bool)
    centred = np.where(m, img - img[m].mean(), 0.0)
    n_rows, n_cols = centred.shape
    power = np.abs(np.fft.fft2(centred)) ** 2 / (centred.size * m.sum())
    fy = np.fft.fftfreq(n_rows)[:, None]
    fx = np.fft.fftfreq(n_cols)[None, :]
    f_cpd = np.hypot(fy, fx) / deg_per_px
    ring = np.round(np.hypot(fy, fx) * max(n_rows, n_cols)).astype(int)
    lo, hi = band_cpd
    in_band = (f_cpd >= lo) & (f_cpd <= hi)
    sums = np.bincount(ring[in_band], weights=power[in_band])
    ring_power = sums[np.bincount(ring[in_band]) > 0]            # the rings the band holds
    return float(math.sqrt(ring_power.mean() * len(ring_power))) if len(ring_power) else 0.0


def scene_contrast(scene: str, seed: int = 0) -> dict:
    """C_RMS, C_MAD and C_RAPS of what the sensor sees of a scene at the start of every trial
    (the fisheye view, camera frame = world frame, no noise), inside the image circle."""
    image = renderer_for(scene, seed).render(np.eye(3))
    mask = geometry.circle_mask()
    metrics = contrast_metrics(image, mask)
    metrics["C_RAPS"] = raps_contrast(image, mask)
    return metrics


def illumination(scene: str, axis: float, rate: float, change: str, seed: int = 0,
                 duration: float = 4.0) -> dict:
    """A rotation during which the light changes at ILLUMINATION_T_S: median axis estimate and
    valid share before the change, during the 0.25 s after it, and over the last 0.5 s (2.5..3 s
    after it). The paper's estimate in the windows' own fields, the gradient's in
    out["gradient"][window] (the same frames)."""
    spec = ILLUMINATIONS[change]
    light = (illumination_step(ILLUMINATION_T_S, spec[1]) if spec[0] == "step"
             else _flicker_after(ILLUMINATION_T_S, spec[1], spec[2]))
    sensor = SimulatedSensor(scene, ConstantRotation(axis, rate), seed=seed,
                             illumination=light, renderer=renderer_for(scene, seed))
    n = int(round(duration * sensor.fps))
    t = np.arange(n) / sensor.fps
    axes = np.full(n, np.nan)
    grad_axes = np.full(n, np.nan)
    gains = np.zeros(n)
    for k in range(n):
        r, _ = sensor.step()
        axes[k] = r.paper.axis_deg          # the paper's, whichever estimator the pipeline chose
        grad_axes[k] = r.gradient.axis_deg
        gains[k] = r.gain
    windows = {"before": (ILLUMINATION_T_S - 0.5, ILLUMINATION_T_S),
               "transient": (ILLUMINATION_T_S, ILLUMINATION_T_S + 0.25),
               "after": (duration - 0.5, duration)}

    def window(values: np.ndarray, sel: np.ndarray) -> dict:
        est = values[sel]
        ok = np.isfinite(est)
        return {"valid_fraction": float(ok.mean()), "axis_deg": float(np.median(est[ok])) if ok.any() else math.nan}

    out = {}
    for name, (a, b) in windows.items():
        out[name] = window(axes, (t >= a) & (t < b))
    out["gradient"] = {name: window(grad_axes, (t >= a) & (t < b)) for name, (a, b) in windows.items()}
    out["gain_before"] = float(gains[int(ILLUMINATION_T_S * sensor.fps) - 1])
    out["gain_end"] = float(gains[-1])
    return out


def _flicker_after(t0: float, depth: float, freq: float):
    flicker = illumination_flicker(depth, freq)
    return lambda t: 1.0 if t < t0 else flicker(t)


def flight_trial(world: str, scene: str, axis: float, rate: float, direction: str, v_over_d: float, seed: int = 0,
                 cameras: int = 2, arithmetic: str = "float", noise_model: str = "fixed", noise: float = 1.0,
                 light: float = 1.0, flicker_hz: float = 100.0, flicker_depth: float = 0.0, blur: bool = False,
                 focal_scale: float = 1.0, centre_du: float = 0.0, centre_dv: float = 0.0,
                 settled: bool = False) -> dict:
    """A flight trial (sensor_core.trials.run_flight_trial): a rotation while flying in a world, with
    the camera's options (simulator.CameraOptions); camera 0 alone and both cameras fused, both
    estimators."""
    options = CameraOptions(noise=noise_model, light=light, flicker_hz=flicker_hz, flicker_depth=flicker_depth,
                            blur=blur, lens=Lens(focal_scale, (centre_du, centre_dv)))
    r = run_flight_trial(world, scene, axis, rate, direction, v_over_d, seed=seed, cameras=cameras,
                         config=PipelineConfig(arithmetic=arithmetic), options=options,
                         noise_fraction=NOISE_FRACTION * noise, settled_gain=settled)
    out = _fields(r)
    out["cameras"] = [_fields(c) for c in r.cameras]
    return out


def alignment_trial(scene: str, seed: int = 0, focal_scale: float = 1.0, centre_du: float = 0.0,
                    centre_dv: float = 0.0, mount_turn_deg: float = 0.0) -> dict:
    """The online alignment against a perfect gyro (sensor_core.trials.run_alignment_trial), the true
    lens off its nominal (focal_scale, centre) or the camera yawed on its mount (turned about its Z
    axis) by mount_turn_deg; both estimators."""
    options = CameraOptions(lens=Lens(focal_scale, (centre_du, centre_dv)), mount_error_deg=(0.0, 0.0, mount_turn_deg))
    return run_alignment_trial(scene, seed=seed, options=options)


KINDS = {
    "trial": trial,
    "flight_trial": flight_trial,
    "alignment_trial": alignment_trial,
    "grating": grating,
    "rf_sweep": rf_sweep,
    "scene_contrast": scene_contrast,
    "illumination": illumination,
}
