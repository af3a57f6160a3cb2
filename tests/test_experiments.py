"""The experiment harness on tiny sweeps: the science of each task, the cache, the executors
(inline, process pool, a dask LocalCluster), the command line and the report it writes."""

import contextlib
import io
import json
import math
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from sensor_core import PipelineConfig, geometry
from sensor_core.experiments import EXPERIMENTS, alignment, axis, flight, rate, receptive_fields, velocity
from sensor_core.inertial import axis_difference_deg
from sensor_core.experiments.cli import main
from sensor_core.experiments.report import FIGURES
from sensor_core.experiments.receptive_fields import bin_directions, rotation_template
from sensor_core.experiments.runner import Cache, InlineExecutor, run_tasks
from sensor_core.experiments.tasks import (DEG_PER_PX, RAPS_BAND_CPD, Task, equisolid_bin, grating,
                                           raps_contrast, rf_sweep, run_task)
from sensor_core.estimator import FLAG_AXIS_VALID, FLAG_RATE_SATURATED, FLAG_RATE_VALID
from sensor_core.simulator import ConstantRotation, SimulatedSensor
from sensor_core.trials import FUSION_RULES, renderer_for

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


# --------------------------------------------------------------------------------------------
# tasks: the science


@pytest.mark.slow
def test_grating_response_is_direction_selective_and_tuned():
    down = grating(24.0, 7.3, duration=0.6)["vs7"]
    up = grating(24.0, -7.3, duration=0.6)["vs7"]
    slow = grating(24.0, 1.0, duration=0.6)["vs7"]
    fast = grating(24.0, 40.0, duration=0.6)["vs7"]
    assert down > 0 > up                        # VS cells: downward is the preferred direction
    assert down > 2 * slow and down > 2 * fast  # a temporal-frequency optimum between 1 and 40 Hz


@pytest.mark.slow
def test_a_square_sweeping_down_a_cells_column_excites_that_cell():
    az = float(geometry.VS_CENTRES_DEG[2])      # VS3's column
    down = rf_sweep("v", az, -1, bins=12)
    up = rf_sweep("v", az, 1, bins=12)

    def total(res, cell):
        return sum(dend[cell] for _, _, dend, _ in res["cells"]) / sum(n for _, n, _, _ in res["cells"])

    assert total(down, 2) > 0 > total(up, 2)
    assert total(down, 2) > 5 * abs(total(down, 7))      # VS8 looks elsewhere


def test_equisolid_bins_hold_equal_solid_angles():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(400_000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v = v[v[:, 0] > 0]                                    # uniform on the frontal hemisphere
    az = np.degrees(np.arctan2(v[:, 1], v[:, 0]))
    el = np.degrees(np.arcsin(v[:, 2]))
    row, col = equisolid_bin(az, el, 12)
    counts = np.bincount(row * 12 + col, minlength=144).reshape(12, 12)
    _, inside = bin_directions(12)
    # bins wholly inside the disc (the rim bins are cut by the circle)
    centre = (np.arange(12) + 0.5) / 6 - 1
    full = np.hypot(np.abs(centre)[None, :] + 1 / 12, np.abs(centre)[:, None] + 1 / 12) <= 1
    c = counts[full & inside]
    assert c.std() / c.mean() < 0.05, c


def test_rotation_template_is_zero_on_the_axis_and_signed_by_the_right_hand_rule():
    t = rotation_template(0.0, 36)                        # roll
    # equator, right edge (VS10 side) moves down, left edge up; the centre (on the axis) not at all
    assert t[17, 35] > 0.9 and t[17, 0] < -0.9
    assert abs(t[17, 17]) < 0.1


def test_raps_contrast_measures_power_within_the_sensors_band():
    n = geometry.IMAGE_SIZE
    x = np.arange(n) * DEG_PER_PX
    mask = np.ones((n, n), bool)
    in_band = 0.5 + 0.2 * np.sin(2 * np.pi * 0.2 * x)[None, :].repeat(n, 0)       # 0.2 cycles/deg
    below = 0.5 + 0.2 * np.sin(2 * np.pi * 0.01 * x)[None, :].repeat(n, 0)        # 0.01 cycles/deg
    assert RAPS_BAND_CPD[0] < 0.2 < RAPS_BAND_CPD[1]
    assert raps_contrast(in_band, mask) == pytest.approx(0.2 / math.sqrt(2), rel=0.1)   # the grating's RMS
    assert raps_contrast(below, mask) < 0.02
    assert raps_contrast(np.full((n, n), 0.5), mask) == 0.0


# --------------------------------------------------------------------------------------------
# runner: cache and executors


TINY = [Task.make("trial", scene="A", axis=a, rate=60.0, seed=0, arithmetic="float", coupling="shipped",
                  noise=1.0) for a in (-20.0, 30.0)]


def test_tasks_with_equal_parameters_are_one_task():
    a = Task.make("trial", scene="A", axis=1.0, rate=2.0)
    b = Task.make("trial", rate=2.0, axis=1.0, scene="A")
    assert a == b and hash(a) == hash(b) and Cache.key(a) == Cache.key(b)
    with pytest.raises(ValueError):
        Task.make("no-such-kind")


def test_a_one_camera_trial_is_the_task_it_always_was():
    # cameras=1 drops out of the task, so a one-camera trial keeps its cache key from before two cameras
    assert Task.make("trial", **TINY[0].args, cameras=1) == TINY[0]
    assert Cache.key(TINY[0]) == "0493b21ba49ad05244a73200"
    assert Task.make("trial", **TINY[0].args, cameras=2) != TINY[0]


@pytest.mark.slow
def test_a_two_camera_trial_fuses_a_roll_seen_from_both_ends():
    single = run_task(Task.make("trial", scene="B", axis=0.0, rate=60.0))
    rig = run_task(Task.make("trial", scene="B", axis=0.0, rate=60.0, cameras=2))
    assert rig["cameras"][0] == single                             # camera 0 is the one-camera sensor
    assert abs(rig["axis_deg"]) < 5.0 and rig["rate_dps"] > 0      # the fused body-frame estimate
    assert rig["valid_fraction"] > 0.9 and rig["both_fraction"] > 0.9
    back = rig["cameras"][1]                                       # camera 1 in its own frame: rate -60
    assert back["rate_true_dps"] == -60.0 and back["rate_dps"] < 0 and abs(back["axis_deg"]) < 5.0
    assert rig["rules"]["shipped"] == {k: rig[k] for k in rig["rules"]["shipped"]}
    assert rig["rules"]["shipped"] == rig["rules"]["slope"]        # fusion.fuse weights by |slope| (docs say so)
    assert set(rig["rules"]) == set(FUSION_RULES)
    g = rig["gradient"]                                            # one fit of both cameras' sums, body frame
    assert abs(g["axis_deg"]) < 1.0 and g["rate_dps"] == pytest.approx(60.0, rel=0.1)
    assert g["valid_fraction"] > 0.9 and g["both_fraction"] > 0.9
    assert back["gradient"]["rate_dps"] == pytest.approx(-60.0, rel=0.1)   # camera 1's own frame: -body rate


@pytest.mark.slow
def test_a_trial_reduces_the_papers_estimate_and_the_gradients_from_the_same_frames():
    """The trial's named fields are the paper's estimate even though the pipeline's default is the
    gradient (StepResult.axis_deg is then the gradient's); "gradient" is the gradient's. Each is checked
    against a sensor whose pipeline chooses that estimator, reduced by hand over the last 0.5 s."""
    res = run_task(Task.make("trial", scene="D", axis=30.0, rate=100.0))
    for estimator, got in (("paper", res), ("gradient", res["gradient"])):
        sensor = SimulatedSensor("D", ConstantRotation(30.0, 100.0), seed=0, renderer=renderer_for("D", 0),
                                 config=PipelineConfig(estimator=estimator))
        window = [sensor.step()[0] for _ in range(350)][175:]
        axes = [r.axis_deg for r in window if math.isfinite(r.axis_deg)]
        rates = [r.rate_dps for r in window if math.isfinite(r.rate_dps)]
        assert got["axis_deg"] == float(np.median(axes)) and got["rate_dps"] == float(np.median(rates)), estimator
        assert got["valid_fraction"] == len(axes) / len(window)
    # the two differ on D (its sky pulls the paper's crossing), so the test tells them apart
    assert abs(res["axis_deg"] - res["gradient"]["axis_deg"]) > 0.5
    assert abs(res["gradient"]["axis_deg"] - 30.0) < 1.0 and res["gradient"]["rate_dps"] == pytest.approx(100.0, rel=0.1)


class _Camera:
    """What a fusion rule reads of a camera's StepResult."""

    def __init__(self, axis, rate, slope, flags=FLAG_AXIS_VALID | FLAG_RATE_VALID, axon=(1.0, -1.0)):
        self.axis_deg, self.rate_dps, self.slope, self.flags, self.axon = axis, rate, slope, flags, np.array(axon)


def test_the_fusion_rules_weigh_the_cameras_as_they_say():
    front, back = _Camera(10.0, 50.0, 3.0), _Camera(30.0, -70.0, -1.0)     # camera 1's rate is -body rate
    assert FUSION_RULES["equal"]([front, back]).axis_deg == pytest.approx(20.0)
    assert FUSION_RULES["equal"]([front, back]).rate_dps == pytest.approx(60.0)
    assert FUSION_RULES["slope"]([front, back]) == FUSION_RULES["shipped"]([front, back])
    assert 10.0 < FUSION_RULES["slope2"]([front, back]).axis_deg < FUSION_RULES["slope"]([front, back]).axis_deg
    steeper = FUSION_RULES["steeper"]([front, back])
    assert (steeper.axis_deg, steeper.rate_dps, steeper.cameras) == (10.0, 50.0, 0b01)
    quiet = _Camera(30.0, -70.0, -1.0, axon=(0.1, -0.1))                # same slope, a tenth of the motion: steeper shape
    assert FUSION_RULES["steepness"]([front, quiet]).axis_deg > 20.0
    saturated = _Camera(30.0, math.nan, -1.0, flags=FLAG_AXIS_VALID | FLAG_RATE_SATURATED)
    for rule in FUSION_RULES.values():
        f = rule([front, saturated])
        assert math.isfinite(f.axis_deg)
        assert math.isnan(f.rate_dps) or f.cameras == 0b01        # only the steeper rule may leave it out


def test_cache_round_trip_keeps_nan_and_is_keyed_by_code(tmp_path):
    task = TINY[0]
    cache = Cache(tmp_path, "fingerprint-1")
    assert cache.get(task) is None
    cache.put(task, {"x": 1.5, "missing": math.nan, "list": [1.0, math.nan]}, seconds=0.25)
    got, seconds = cache.get(task)
    assert seconds == 0.25
    assert got["x"] == 1.5 and math.isnan(got["missing"]) and math.isnan(got["list"][1])
    assert Cache(tmp_path, "fingerprint-2").get(task) is None      # the model changed: recompute
    cache._path(task).write_text('{"task": ')                       # a half-written file
    assert cache.get(task) is None


@pytest.mark.process
def test_results_are_the_same_inline_in_a_process_pool_and_from_the_cache(tmp_path):
    cache = Cache(tmp_path, "f")
    inline, stats = run_tasks(TINY, InlineExecutor(), Cache(None), progress=False)
    assert stats["computed"] == 2
    with ProcessPoolExecutor(2) as pool:
        pooled, _ = run_tasks(TINY, pool, cache, progress=False)
    again, stats = run_tasks(TINY, InlineExecutor(), cache, progress=False)
    assert stats == {**stats, "cached": 2, "computed": 0}
    for t in TINY:
        assert inline[t] == pooled[t] == again[t]
        assert abs(inline[t]["axis_deg"] - t.args["axis"]) < 5      # and they are estimates of the axis


@pytest.mark.process
def test_a_dask_local_cluster_runs_the_same_tasks():
    import distributed          # the test extra installs it: a missing one fails here, loudly
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        remote, stats = run_tasks(TINY, client.get_executor(), Cache(None), progress=False)
    local, _ = run_tasks(TINY, InlineExecutor(), Cache(None), progress=False)
    assert stats["computed"] == 2
    assert remote == local


@pytest.mark.process
def test_the_command_line_runs_on_a_dask_scheduler_by_address(monkeypatch, capsys):
    import distributed          # the test extra installs it: a missing one fails here, loudly
    monkeypatch.setattr(rate, "sweep", lambda quick: {"scenes": ["A"], "rates": [30.0, 300.0], "seeds": [0]})
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        assert main(["rate", "--quick", "--scheduler", cluster.scheduler_address, "--no-cache",
                     "--json", "--no-progress"]) == 0
    doc = json.loads(capsys.readouterr().out)
    # two rates, each with one camera and with two
    assert doc["meta"]["computed"] == 4 and doc["meta"]["executor"].startswith("dask scheduler tcp://")
    assert doc["results"]["rate"]["scenes"]["A"]["slope_mean"][1] > doc["results"]["rate"]["scenes"]["A"]["slope_mean"][0]


# --------------------------------------------------------------------------------------------
# command line and report, on sweeps shrunk to a few tasks


@pytest.fixture
def tiny_sweeps(monkeypatch):
    monkeypatch.setattr(velocity, "WAVELENGTHS_DEG", (24.0,))
    monkeypatch.setattr(velocity, "sweep", lambda quick: {"tf_hz": [2.0, 7.0, 20.0], "seeds": [0]})
    monkeypatch.setattr(receptive_fields, "sweep", lambda quick: {"bins": 6, "lines": 2, "seeds": [0]})
    monkeypatch.setattr(axis, "sweep", lambda quick: {
        "scenes": ["A"], "axes": [0.0], "rates": [60.0], "fig9_rates": [60.0], "fig9_axes": [0.0],
        "effect_axes": [0.0], "effect_rates": [60.0], "illumination_scenes": ["A"], "illumination_axes": [0.0],
        "illuminations": ["constant", "dim x0.25"], "other_seeds": [1], "controls": ["D-no-sky"],
        "cal_scenes": ["cal-pink"], "cal_seeds": [0], "cal_axes": [-40.0, 0.0, 40.0], "cal_rates": [60.0]})
    monkeypatch.setattr(rate, "sweep", lambda quick: {"scenes": ["A"], "rates": [30.0, 60.0, 300.0], "seeds": [0]})
    monkeypatch.setattr(flight.TRANSLATION, "_sweep", lambda quick: {
        "worlds": ["room"], "scenes": ["B"], "directions": ["vertical"], "v_over_d": [0.5],
        "rotations": [(45.0, 100.0), (0.0, 0.0)]})
    for experiment, extra in ((flight.FLICKER, {"flickers": [(100.0, 0.5)]}), (flight.NOISE, {"lights": [0.25]}),
                              (flight.LENS, {"lenses": ["nominal", "focal x1.02"]}), (flight.BLUR, {})):
        monkeypatch.setattr(experiment, "_sweep", lambda quick, extra=extra: {
            "worlds": ["panorama"], "scenes": ["E"], "rotations": [(45.0, 100.0)], **extra})
    monkeypatch.setattr(alignment, "sweep", lambda quick: {"scenes": ["E"], "conditions": ["centre u+1 px"]})


@pytest.mark.slow
def test_all_writes_results_and_figures_and_then_comes_from_the_cache(tiny_sweeps, tmp_path, capsys):
    out, cache = tmp_path / "docs", tmp_path / "cache"
    args = ["all", "--quick", "--jobs", "1", "--out", str(out), "--cache", str(cache), "--no-progress"]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "computed" in printed and "Axis accuracy" in printed
    md = (out / "results.md").read_text()
    for heading in ("Fig. 5", "Figs. 6 and 7", "Table 1", "Fig. 10", "Illumination", "Flight: translation",
                    "Pure translation", "Mains flicker", "The lens", "Motion blur", "The lens, aligned against the gyro"):
        assert heading in md
    assert "3.00°" in md                                   # the paper's RMSD for A beside ours
    for names in FIGURES.values():
        for name in names:
            data = (out / name).read_bytes()
            assert data.startswith(PNG_MAGIC) and len(data) > 5000, name
            assert f"({name})" in md
    assert main(args[:-1] + ["--json", "--no-progress"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["meta"]["computed"] == 0 and doc["meta"]["cached"] == doc["meta"]["tasks"] > 10
    row = doc["results"]["axis"]["table"][0]
    assert row["scene"] == "A" and row["float"]["rmsd_deg"] < 5 and row["C_RAPS"] > 0
    assert set(doc["results"]) == set(EXPERIMENTS)
    dim = doc["results"]["axis"]["illumination"]["dim x0.25"]["after"]
    assert dim["valid_fraction"] > 0.9 and dim["median_shift_deg"] < 3.0    # log + high-pass: light-proof
    two = row["two_cameras"]
    assert two["camera0_identical_to_one_camera"] and two["camera0"]["rmsd_deg"] == row["float"]["rmsd_deg"]
    assert two["fused"]["shipped"]["rmsd_deg"] < 5 and set(two["fused"]) == set(FUSION_RULES)
    assert set(two["other_seeds"]) == {"1"}
    assert "### Two cameras" in md and "two cameras, fused" in md
    fused_rate = doc["results"]["rate"]["two_cameras"]["fused-shipped"]
    assert fused_rate["estimates"] == 2                                    # 30 and 60 deg/s; 300 is beyond the range
    # the comparison: both estimators' rows in the summaries and in results.md
    comp = doc["results"]["axis"]["comparison"]["scenes"]["A"]
    assert set(comp) >= {"paper", "gradient"} and comp["paper"]["float_deg"] == row["float"]["rmsd_deg"]
    assert comp["gradient"]["float_deg"] == row["gradient"]["float"]["rmsd_deg"] < 5
    assert set(doc["results"]["rate"]["comparison"]) == {"paper-1", "gradient-1", "paper-2", "gradient-2"}
    assert "## The paper's estimator and the gradient estimator" in md and "gradient, two cameras" in md
    assert "the gradient estimator |" in md                                # the goals' rows in the summary


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """`python -m sensor_core.experiments {axis,rate} --quick`, as docs/pipeline.md tells people to run it."""
    cache = tmp_path_factory.mktemp("quick-cache")
    docs = {}
    for name in ("axis", "rate"):
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            assert main([name, "--quick", "--jobs", "2", "--cache", str(cache), "--json", "--no-progress"]) == 0
        docs[name] = json.loads(out.getvalue())["results"][name]
        with contextlib.redirect_stdout(io.StringIO()) as text:
            assert main([name, "--quick", "--jobs", "1", "--cache", str(cache), "--no-progress"]) == 0
        docs[name + "-text"] = text.getvalue()
    return docs


@pytest.mark.process
def test_the_quick_run_has_both_estimators_rows(quick_run):
    axis_doc, rate_doc = quick_run["axis"], quick_run["rate"]
    for row in axis_doc["table"]:
        for ar in ("float", "fixed"):
            assert math.isfinite(row["gradient"][ar]["rmsd_deg"]) and row["gradient"][ar]["trials"] == row[ar]["trials"]
        assert math.isfinite(row["gradient"]["two_cameras"]["fused"]["rmsd_deg"])
    assert set(axis_doc["comparison"]["met"]) == {"paper", "gradient"}
    for key in ("paper-1", "gradient-1", "paper-2", "gradient-2"):
        assert set(rate_doc["comparison"][key]["scenes"]) == {"A", "D"}
    assert "Paper vs gradient estimator" in quick_run["axis-text"] and "gradient:" in quick_run["axis-text"]
    assert "gradient 2 cameras" in quick_run["rate-text"] and "paper    1 camera" in quick_run["rate-text"]


@pytest.mark.process
def test_the_quick_run_shows_a_contrast_free_rate_and_its_range_flag(quick_run):
    """The physics of the comparison on the quick run's own numbers. The paper's rate is the slope at
    the crossing, which grows with the square of the contrast: A (C_RAPS 0.21) reads high, D (0.05)
    low, more than 2x apart. The gradient's least squares divides contrast out: A and D within 20 %
    of each other and of the truth. Beyond the blur's width per frame it aliases (its raw fit falls
    again) and the residual flags it: every panorama withheld at 2000 deg/s, none below 500."""
    rate_doc = quick_run["rate"]
    a, d = rate_doc["scenes"]["A"], rate_doc["scenes"]["D"]
    assert a["median_ratio"] / d["median_ratio"] > 2.0                       # the paper's: contrast-bound
    ga, gd = a["gradient"], d["gradient"]
    assert ga["median_ratio"] / gd["median_ratio"] == pytest.approx(1.0, abs=0.2)
    for g in (ga, gd):
        assert g["median_ratio"] == pytest.approx(1.0, abs=0.2) and g["rate_valid"] == 1.0
        assert g["monotone_to_dps"] >= 500.0 and g["unflagged_beyond"] == 0
        assert g["withheld"][-1] == 1.0 and math.isfinite(g["flagged_from_dps"])   # 2000 deg/s: all withheld
        raw = g["raw_rate_mean"]
        assert raw[-1] < 0.8 * max(raw)                                      # the raw fit falls again: aliasing
    two = rate_doc["two_cameras_gradient"]["fused"]
    assert two["median_abs_rel_error"] < 0.2
    # the axis: the gradient does not see D's sky as the VS profile does; fixed point follows float
    comp = quick_run["axis"]["comparison"]["scenes"]
    assert comp["D"]["gradient"]["float_deg"] < comp["D"]["paper"]["float_deg"] / 3
    for sc in ("A", "D"):
        assert abs(comp[sc]["gradient"]["fixed_minus_float_deg"]) <= 0.2


def one_line(err: str) -> str:
    """The single line a bad invocation printed on stderr (docs/pipeline.md: one sentence)."""
    assert err.endswith("\n") and err.count("\n") == 1, err
    return err.rstrip("\n")


@pytest.mark.slow
def test_bad_options_end_with_one_sentence(tmp_path, capsys):
    assert main(["rate", "--quick", "--jobs", "0"]) == 2
    assert one_line(capsys.readouterr().err) == "experiments: --jobs must be at least 1"
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["rate", "--quick", "--out", str(blocker / "sub"), "--no-cache"]) == 2
    assert one_line(capsys.readouterr().err).startswith(
        f"experiments: cannot write to the output directory {blocker / 'sub'}: ")
    assert main(["rate", "--quick", "--scheduler", "tcp://127.0.0.1:9", "--no-cache"]) == 2
    assert one_line(capsys.readouterr().err).startswith(
        "experiments: cannot reach the dask scheduler at tcp://127.0.0.1:9: ")
    with pytest.raises(SystemExit) as exit_info:          # argparse: an unknown experiment
        main(["no-such-experiment"])
    assert exit_info.value.code == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "Traceback" not in captured.err
    # argparse prints its usage block first; the sentence is the last line
    assert captured.err.splitlines()[-1] == (
        "python -m sensor_core.experiments: error: argument experiment: invalid choice: 'no-such-experiment' "
        "(choose from 'velocity-tuning', 'receptive-fields', 'axis', 'rate', 'translation', 'flicker', 'noise', "
        "'lens', 'blur', 'alignment', 'all')")


# the smallest parameters that still exercise each kind of task (docs/pipeline.md: what each measures)
SMALLEST = {
    # 1 s of rotation at 60 deg/s about the equatorial axis at azimuth 30 deg
    "trial": dict(scene="A", axis=30.0, rate=60.0, seed=0),
    # 0.3 s of a 24 deg grating drifting downward at the optimum
    "grating": dict(wavelength=24.0, tf=7.3, duration=0.3),
    # one downward sweep of VS3's column (1.8 s of sensor time), 6x6 bins
    "rf_sweep": dict(orientation="v", line=-46.25, direction=-1, bins=6),
    "scene_contrast": dict(scene="A", seed=0),
    # 1.5 s: the light drops to a quarter at 1 s; "after" is then the last 0.5 s
    "illumination": dict(scene="A", axis=-20.0, rate=60.0, change="dim x0.25", duration=1.5),
    # 0.6 s of a 100 deg/s rotation about 45 deg while climbing at v/D 0.5 rad/s in the room, two cameras
    "flight_trial": dict(world="room", scene="B", axis=45.0, rate=100.0, direction="vertical", v_over_d=0.5),
    # 10.8 s of turns about nine axes with the lens centre 1 px off: the alignment against a perfect gyro
    "alignment_trial": dict(scene="E", centre_du=1.0),
}


@pytest.mark.slow
def test_every_task_kind_a_plan_uses_runs(tiny_sweeps):
    kinds = {t.kind for m in EXPERIMENTS.values() for t in m.plan(True)}
    assert kinds == {"trial", "grating", "rf_sweep", "scene_contrast", "illumination", "flight_trial",
                     "alignment_trial"} == set(SMALLEST)
    results = {kind: run_task(Task.make(kind, **params)) for kind, params in SMALLEST.items()}

    trial = results["trial"]
    assert trial["valid_fraction"] > 0.8
    assert abs(trial["axis_deg"] - 30.0) < 5.0                  # the estimate finds the axis
    assert trial["slope"] > 0 and trial["rate_dps"] > 0        # positive rate: the profile rises

    g = results["grating"]
    assert g["vs7"] > 0 and g["vs_mean"] > 0                     # downward drift: VS cells excited
    assert g["velocity_dps"] == pytest.approx(7.3 * 24.0)

    rf = results["rf_sweep"]
    frames = sum(n for _, n, _, _ in rf["cells"])
    assert rf["bins"] == 6 and frames == round(180 / 120 * 350)   # 525 frames, all in the front half
    vs = np.sum([dend for _, _, dend, _ in rf["cells"]], axis=0)[:10]
    assert vs[2] > 0 and vs[2] == vs.max()                      # VS3, whose column it swept, most

    c = results["scene_contrast"]
    assert 0 < c["C_MAD"] < 0.5 and 0 < c["C_RAPS"] < c["std"]
    assert all(math.isfinite(v) for v in c.values())

    light = results["illumination"]
    assert light["before"]["valid_fraction"] > 0.8 and abs(light["before"]["axis_deg"] + 20.0) < 5.0
    assert light["after"]["valid_fraction"] > 0.8 and abs(light["after"]["axis_deg"] + 20.0) < 5.0
    # the automatic gain answers the dimming: the 1-s low-pass of the mean pixel falls by
    # 0.75 (1 - exp(-t)) of the target, and the gain grows by 0.25/s times that relative error:
    # 0.25 * 0.75 * (0.5 - (1 - exp(-0.5))) = +2.0 % in 0.5 s
    assert light["gain_end"] / light["gain_before"] == pytest.approx(1.020, abs=0.008)

    # climbing beside walls: camera 0 alone reads part of the translation as rotation (its fit's rate
    # reads low), and the joint fit with the translation says so: the reading is withheld
    # ("translation dominant"); the backward camera sees the translation's flow the same way round and
    # the rotation's reversed, so the two cameras' fused fit cancels much of it and is read
    climb = results["flight_trial"]
    assert climb["v_over_d"] == pytest.approx(0.5, rel=0.25) and 0.5 < climb["speed_mps"] < 2.0
    one = climb["cameras"][0]["gradient"]
    fused = climb["fused_gradient"]
    assert one["raw_rate_dps"] < 95.0 and one["valid_fraction"] < 0.1
    fused_error = abs(float(axis_difference_deg(fused["axis_deg"], 45.0)))
    assert fused["valid_fraction"] > 0.9 and fused_error < 2.0 and abs(fused["rate_dps"] - 100.0) < 100.0 - one["raw_rate_dps"]

    # a lens centre 1 px off turns every axis by about 0.7 deg (the same sign on every held-out axis);
    # the alignment learnt against the gyro on other axes turns it back
    lens = results["alignment_trial"]["gradient"]
    assert lens["without"]["mean_deg"] > 0.5 and lens["without"]["rms_deg"] > 0.5
    assert lens["aligned"]["rms_deg"] < 0.3 and abs(lens["aligned"]["mean_deg"]) < 0.15
    assert -0.9 < lens["axis_offset_deg"] < -0.4 and lens["frames"] > 1000
