# Two commands do the whole set-up on a fresh machine: `make run` and `make test`.
VENV   ?= .venv
PYTHON ?= python3
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.installed-stamp

.PHONY: run test test-fast lint bench calibration accuracy experiments clean

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[test]"
	$(PY) -m transports.standin.kernels
	@touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/groundstation --simulate

lint: $(STAMP)
	$(VENV)/bin/lint-imports

test: $(STAMP) lint
	QT_QPA_PLATFORM=offscreen $(PY) -m pytest -q

# the developer's loop: no test that starts a process, opens a window or computes for seconds
# (tests/conftest.py)
test-fast: $(STAMP) lint
	QT_QPA_PLATFORM=offscreen GS_TEST_TIER=fast $(PY) -m pytest -q -n 2 -m "not process and not window and not slow"

bench: $(STAMP)
	$(PY) benchmarks/bench_pipeline.py
	$(PY) benchmarks/bench_render.py
	$(PY) benchmarks/bench_codecs.py
	$(PY) benchmarks/bench_links.py
	$(PY) benchmarks/bench_gui.py
	$(PY) benchmarks/bench_record.py
	$(PY) benchmarks/bench_standin.py
	$(PY) benchmarks/bench_can_tap.py

calibration: $(STAMP)
	$(PY) scripts/make_calibration.py

accuracy: $(STAMP)
	$(PY) benchmarks/accuracy.py

experiments: $(STAMP)
	$(PY) -m sensor_core.experiments all

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
