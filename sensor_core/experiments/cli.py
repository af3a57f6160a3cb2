"""python -m sensor_core.experiments: run the paper's experiments, print, plot, write results.md.

    python -m sensor_core.experiments all                 # full sweeps -> docs/results.md + PNGs
    python -m sensor_core.experiments axis --quick        # reduced sweep, a minute or two
    python -m sensor_core.experiments rate --jobs 2 --json > rate.json
    python -m sensor_core.experiments all --scheduler tcp://10.0.0.5:8786   # a dask cluster
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import sys
from pathlib import Path

from . import EXPERIMENTS, report
from .runner import Cache, ExecutorFactory, json_safe, code_fingerprint, default_cache_dir, run_tasks

_CHECKOUT = Path(__file__).resolve().parents[2]
# a source checkout regenerates its own docs/ wherever the command runs from; an installed copy ./docs
DEFAULT_DOCS = _CHECKOUT / "docs" if (_CHECKOUT / "pyproject.toml").exists() else Path("docs")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m sensor_core.experiments",
                                 description="Reproduce the paper's section 4 in simulation.",
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("experiment", choices=[*EXPERIMENTS, "all"])
    ap.add_argument("--quick", action="store_true", help="a reduced sweep (about 1-2 min for all on 2 cores)")
    ap.add_argument("--json", action="store_true", help="print the results as JSON on stdout")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="worker processes (default: all cores)")
    ap.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="run on a dask.distributed cluster (e.g. tcp://host:8786) instead of local processes")
    ap.add_argument("--cache", type=Path, default=None, metavar="DIR",
                    help=f"result cache (default {default_cache_dir()})")
    ap.add_argument("--no-cache", action="store_true", help="compute every task, store nothing")
    ap.add_argument("--out", type=Path, default=None, metavar="DIR",
                    help=f"write the figures (and, for all, results.md) here; `all` defaults to {DEFAULT_DOCS} "
                         "unless --quick")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    return ap


def _fail(message: str) -> int:
    print(f"experiments: {message}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if args.jobs < 1:
        return _fail("--jobs must be at least 1")
    names = list(EXPERIMENTS) if args.experiment == "all" else [args.experiment]
    out = args.out
    if out is None and args.experiment == "all" and not args.quick:
        out = DEFAULT_DOCS
    if out is not None:
        try:
            out.mkdir(parents=True, exist_ok=True)
            probe = out / ".write-test"
            probe.write_text("")
            probe.unlink()
        except OSError as exc:
            return _fail(f"cannot write to the output directory {out}: {exc.strerror or exc}")
    fingerprint = code_fingerprint()
    try:
        cache = Cache(None if args.no_cache else (args.cache or default_cache_dir()), fingerprint)
    except OSError as exc:
        return _fail(f"cannot use the cache directory {args.cache or default_cache_dir()}: {exc.strerror or exc}")
    quick = args.quick
    tasks = [t for n in names for t in EXPERIMENTS[n].plan(quick)]
    label = args.experiment + (" (quick)" if quick else "")
    try:
        with ExecutorFactory(args.jobs, args.scheduler) as executor:
            results, stats = run_tasks(tasks, executor, cache, label=label, progress=not args.no_progress)
    except RuntimeError as exc:
        return _fail(str(exc))
    except KeyboardInterrupt:
        print("experiments: interrupted; finished tasks are cached", file=sys.stderr)
        return 130
    summaries = {}
    for n in names:
        mine = {t: results[t] for t in EXPERIMENTS[n].plan(quick)}
        summaries[n] = EXPERIMENTS[n].summarise(mine, quick)
    executor_name = (f"dask scheduler {args.scheduler}" if args.scheduler
                     else "1 process" if args.jobs == 1 else f"{args.jobs} processes")
    meta = {"command": "python -m sensor_core.experiments " + " ".join(argv if argv is not None else sys.argv[1:]),
            "date": _dt.date.today().isoformat(), "sweep": "quick" if quick else "full",
            "fingerprint": fingerprint, "executor": executor_name, **stats}
    written = []
    if out is not None:
        try:
            for n in names:
                written += report.draw(n, summaries[n], out)
            if args.experiment == "all":
                path = out / "results.md"
                path.write_text(report.markdown(summaries, meta))
                written.append(path)
        except RuntimeError as exc:
            return _fail(str(exc))
    if args.json:
        json.dump(json_safe({"meta": meta, "results": summaries}), sys.stdout)
        sys.stdout.write("\n")
    else:
        for n in names:
            print(EXPERIMENTS[n].text(summaries[n]))
            print()
        print(f"{stats['tasks']} tasks: {stats['cached']} from the cache, {stats['computed']} computed in "
              f"{stats['seconds']:.1f} s on {executor_name} (all tasks: {stats['task_seconds']:.0f} worker-seconds)")
        for p in written:
            print(f"wrote {p}")
    return 0
