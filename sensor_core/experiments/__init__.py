"""The paper's experiments (section 4) with this project's simulator and pipeline.

    python -m sensor_core.experiments {velocity-tuning, receptive-fields, axis, rate,
                                       translation, flicker, noise, lens, blur, alignment, all}

Each experiment is a module with plan(quick) -> [Task] and summarise(results, quick) -> dict;
tasks.py holds the pure computations, runner.py runs them on any concurrent.futures.Executor with
a cache, report.py draws the figures and docs/results.md. Nothing else in sensor_core imports this
package (an import-linter contract says so).
"""

from . import alignment, axis, flight, rate, receptive_fields, velocity
from .tasks import Task, run_task

EXPERIMENTS = {m.NAME: m for m in (velocity, receptive_fields, axis, rate, *flight.EXPERIMENTS, alignment)}

__all__ = ["EXPERIMENTS", "Task", "run_task"]
