"""The pipeline and the simulated camera compute, bit for bit, what they computed before they were
made faster: every StepResult field (flow, dendrites, axon, crossing, slope, axis, rate, flags, reason,
gain, mean pixel, sums, both estimates, translation) and every exposed frame of 64 frames, float
and fixed point, both estimators, in the panorama (scenes A and E) and a world with depth, against
the digests recorded from the code before (tests/pipeline_digest.py, tests/data/pipeline_digest.json).

And the laziness: with the gradient estimator chosen the paper's estimate is made only when
StepResult.paper is read, with the paper's chosen the gradient estimate only when
StepResult.gradient is read, and read late they are what an eager run gives."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.pipeline_digest import FIELDS, RUNS, digest, host_cpu, sensor

RECORD = json.loads((Path(__file__).parent / "data" / "pipeline_digest.json").read_text())


@pytest.mark.parametrize("run", RUNS, ids=[r[0] for r in RUNS])
def test_every_output_is_the_one_recorded_before_the_speed_work(run):
    recorded_on = RECORD["_machine"]["cpu"]
    if run[5] == "float" and host_cpu() != recorded_on:
        pytest.skip(f"the float record was made on a {recorded_on} CPU and this one is a {host_cpu()}: "
                    f"{RECORD['_machine']['why']} (the fixed-point runs are compared here)")
    got = digest(run)
    differ = [f for f in FIELDS if got[f] != RECORD[run[0]][f]]
    assert not differ, f"{run[0]}: these outputs are no longer bit for bit the recorded ones: {differ}"


def _frames_and_results(run, frames: int = 24):
    """A run's exposed frames and its StepResults, of which nothing but the frame is read."""
    s = sensor(run)
    out = []
    for _ in range(frames):
        result, _ = s.step()
        out.append((s.last_frame, result))
    return s.pipeline.config, out


def test_with_the_gradient_chosen_the_papers_estimate_is_made_only_when_read_and_then_as_in_its_frame():
    from sensor_core import Pipeline
    config, runs = _frames_and_results(RUNS[-2])          # the climb: translation flagged, no crossing, ok
    eager = Pipeline(config)
    want = [eager.step(frame).paper for frame, _ in runs]  # read in its frame
    lazy = Pipeline(config)
    made = []
    estimate = lazy.estimator.estimate
    lazy.estimator.estimate = lambda axon: made.append(1) or estimate(axon)
    results = [lazy.step(frame) for frame, _ in runs]
    assert made == []                                     # 24 frames, no paper estimate made
    got = [r.paper for r in reversed(results)][::-1]      # read afterwards, the last frame first
    assert list(map(repr, got)) == list(map(repr, want)) and len(made) == len(runs)
    assert repr([r.crossing_deg for r in results]) == repr([p.crossing_deg for p in want]) and len(made) == len(runs)
    assert {p.reason for p in want} >= {"no crossing", "too little motion"}


def test_with_the_paper_chosen_the_gradient_estimate_is_made_only_when_read_and_then_as_in_its_frame(monkeypatch):
    from sensor_core import Pipeline
    from sensor_core import pipeline as pipeline_module
    config, runs = _frames_and_results(RUNS[-1])          # the climb, fixed point, the paper's estimator
    eager = Pipeline(config)
    want = [eager.step(frame).gradient for frame, _ in runs]
    made = []
    later = pipeline_module.estimate_later
    monkeypatch.setattr(pipeline_module, "estimate_later", lambda state: made.append(1) or later(state))
    lazy = Pipeline(config)
    results = [lazy.step(frame) for frame, _ in runs]
    assert made == []
    for k in (20, 3, 11):                                 # some frames, late and out of order
        assert repr(results[k].gradient) == repr(want[k])     # every number, NaN as NaN
    assert len(made) == 3 and results[20].gradient is results[20].gradient and len(made) == 3
    assert want[20].reason == "translation dominant" and results[20].reason == "no crossing"
    # the chosen estimate's fields were the paper's all along, the gradient's low-pass moved on every frame
    assert list(map(repr, (r.gradient for r in results))) == list(map(repr, want))


def test_a_step_result_stays_frozen_and_pickles_with_both_estimates():
    import pickle

    from sensor_core import Pipeline
    config, runs = _frames_and_results(RUNS[0], frames=3)
    p = Pipeline(config)
    results = [p.step(frame) for frame, _ in runs]
    with pytest.raises(AttributeError):
        results[-1].axis_deg = 0.0
    again = pickle.loads(pickle.dumps(results[-1]))
    assert repr(again.paper) == repr(results[-1].paper) and repr(again.gradient) == repr(results[-1].gradient)
    assert again.sums.tolist() == results[-1].sums.tolist()
