"""Digests of everything the pipeline and the simulated camera compute, frame by frame: the
record that tests/test_pipeline_exact.py compares the current code against (bit for bit: each
array's bytes and each number's repr go into a SHA-256).

    python -m tests.pipeline_digest > tests/data/pipeline_digest.json   # records the current code's
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import sys

import numpy as np

#: the runs the record holds: (name, world, scene, trajectory or None, camera, arithmetic, estimator)
RUNS = (("A-float-gradient", "panorama", "A", None, 0, "float", "gradient"),
        ("A-fixed-gradient", "panorama", "A", None, 0, "fixed", "gradient"),
        ("E-float-paper", "panorama", "E", None, 1, "float", "paper"),
        ("E-fixed-paper", "panorama", "E", None, 1, "fixed", "paper"),
        ("field-float-gradient", "field", "A", "circle", 0, "float", "gradient"),
        ("field-fixed-paper", "field", "A", "circle", 1, "fixed", "paper"),
        # a climb past the room's walls without rotation: the gradient estimator's translation check withholds it
        ("climb-float-gradient", "room", "B", "climb", 0, "float", "gradient"),
        ("climb-fixed-paper", "room", "B", "climb", 0, "fixed", "paper"))
FRAMES = 64


def _value(h, v) -> None:
    if isinstance(v, np.ndarray):
        h.update(str(v.dtype).encode() + str(v.shape).encode())
        h.update(np.ascontiguousarray(v).tobytes())
    elif dataclasses.is_dataclass(v):
        for f in dataclasses.fields(v):
            _value(h, getattr(v, f.name))
    elif isinstance(v, (tuple, list)):
        h.update(b"(")
        for x in v:
            _value(h, x)
        h.update(b")")
    elif v is None:
        h.update(b"None")
    elif isinstance(v, str):
        h.update(v.encode())
    elif isinstance(v, (int, np.integer)) and not isinstance(v, bool):
        h.update(repr(int(v)).encode())
    else:
        h.update(repr(float(v)).encode())


#: the StepResult fields the record holds, each digested over every frame
FIELDS = ("frame", "flow", "dendrites", "axon", "crossing_deg", "slope", "axis_deg", "rate_dps", "flags", "reason",
          "gain", "mean_pixel", "sums", "paper", "gradient", "translation")


def sensor(run):
    from sensor_core import PipelineConfig
    from sensor_core.simulator import CameraOptions
    from transports.standin.camera_process import build_sensor
    from transports.standin.runner import StandInOptions, resolve_motion
    name, world, scene, trajectory, camera, arithmetic, estimator = run
    config = PipelineConfig(arithmetic=arithmetic, estimator=estimator)
    if trajectory == "climb":                       # the flight experiment's climb at v/D 0.5 (tests/test_translation.py)
        from sensor_core.experiments.flight import flight_rig
        from sensor_core.simulator import SimulatedSensor
        rig = flight_rig(world, scene, 0.0, 0.0, "vertical", 0.5, cameras=1)
        first = rig.sensors[0]
        return SimulatedSensor(first.world, first.motion, 0, config, renderer=first.renderer, camera=camera)
    motion = resolve_motion(StandInOptions(world=world, scene=scene, trajectory=trajectory, serial=None,
                                           control_port=None))
    return build_sensor((world, scene, 0), motion, 0, config, camera, CameraOptions())


def digest(run, frames: int = FRAMES, read=lambda i: True) -> dict:
    """The digests of one run's fields over `frames` frames. read(i): whether frame i's paper and
    gradient estimates are read (the others are never touched: the laziness must not change a thing)."""
    s = sensor(run)
    hashes = {f: hashlib.sha256() for f in FIELDS}
    for i in range(frames):
        result, _ = s.step()
        values = {"frame": s.last_frame}
        for f in FIELDS[1:]:
            if f in ("paper", "gradient") and not read(i):
                continue
            values[f] = getattr(result, f)
        for f, v in values.items():
            _value(hashes[f], v)
    return {f: h.hexdigest() for f, h in hashes.items()}


def host_cpu() -> str:
    """The CPU numba compiles for (llvmlite's name of it, e.g. znver5)."""
    import llvmlite.binding
    return llvmlite.binding.get_host_cpu_name()


def main() -> int:
    machine = {"cpu": host_cpu(), "why": "numba compiles the float kernels (fastmath) for the host CPU: another "
                                         "vector unit may round the float runs differently; fixed point is integer arithmetic"}
    json.dump({"_machine": machine, **{run[0]: digest(run) for run in RUNS}}, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
