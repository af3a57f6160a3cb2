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

from tests.pipeline_digest import FIELDS, RUNS, digest

RECORD = json.loads((Path(__file__).parent / "data" / "pipeline_digest.json").read_text())


@pytest.mark.parametrize("run", RUNS, ids=[r[0] for r in RUNS])
def test_every_output_is_the_one_recorded_before_the_speed_work(run):
    got = digest(run)
    differ = [f for f in FIELDS if got[f] != RECORD[run[0]][f]]
    assert not differ, f"{run[0]}: these outputs are no longer bit for bit the recorded ones: {differ}"
