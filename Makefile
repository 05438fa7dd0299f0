# running_load: `make demo` runs the main job on the bundled sample, `make test` passes the tests.
# Both create .venv and install the pinned versions (requirements.txt + constraints.txt).
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
SHARED_DATA ?= ../shared/data

# DDS never leaves this machine; each make run gets one domain (tests pick their own per session).
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= 57
export PYTHONDONTWRITEBYTECODE := 1
export MPLBACKEND := Agg

.PHONY: venv demo test test-fast validate bench soak clean

$(VENV)/.installed: requirements.txt constraints.txt setup.py setup.cfg package.xml $(wildcard bin/*)
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt -c constraints.txt
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	install -m 755 bin/* $(VENV)/bin/  # the console scripts on PATH (they run $(VENV)/lib/running_load/*)
	$(PY) -m running_load.cli.compile_kernels  # once: the nodes' first start then takes a second, not a minute
	touch $@

venv: $(VENV)/.installed

demo: venv
	$(PY) -m running_load.cli.live_demo data/sample/alcantara2022_trial03_3.33mps_0deg.csv \
		--body-mass-kg 76.8 --vertical-axis z --ap-axis x

test: venv
	$(PY) -m pytest -q -p no:cacheprovider test lab/tests

# the quick loop while working: the package's tests but those marked slow, on every core, the property test on
# 20 streams; `make test` (every test, the lab's included, one at a time) before a commit
test-fast: venv
	RUNNING_LOAD_PROPERTY_EXAMPLES=20 $(PY) -m pytest -q -p no:cacheprovider -m "not slow" -n auto test

validate: venv
	$(PY) -m lab.validation.grf --data $(SHARED_DATA)/alcantara2022_sacral_accel_grf --out lab/results/validation.md
	$(PY) -m lab.validation.segmentation --data $(SHARED_DATA)/alcantara2022_sacral_accel_grf --out lab/results/validation.md
	$(PY) -m lab.validation.impact --data $(SHARED_DATA) --out lab/results/validation.md
	$(PY) -m lab.validation.calibration --data $(SHARED_DATA)/alcantara2022_sacral_accel_grf --out lab/results/validation.md --jobs 2
	$(PY) -m lab.validation.generalisation --hamner $(SHARED_DATA)/hamner2013_running \
		--alcantara $(SHARED_DATA)/alcantara2022_sacral_accel_grf --out lab/results/validation.md
	$(PY) -m lab.validation.intervals --hamner $(SHARED_DATA)/hamner2013_running \
		--alcantara $(SHARED_DATA)/alcantara2022_sacral_accel_grf --out lab/results/validation.md \
		--constants running_load/features/interval_constants.py
	$(PY) -m lab.validation.runner_metrics --hamner $(SHARED_DATA)/hamner2013_running --out lab/results/validation.md
	$(PY) -m lab.validation.segmented_legs --hamner $(SHARED_DATA)/hamner2013_running --out lab/results/validation.md --jobs 2
	$(PY) -m lab.validation.accuracy --figures lab/results/figures.json --out docs/accuracy.md

bench: venv
	$(PY) lab/benchmarks/bench_fit.py --data $(SHARED_DATA)/alcantara2022_sacral_accel_grf
	$(PY) lab/benchmarks/bench_segmented_legs.py --data $(SHARED_DATA)/alcantara2022_sacral_accel_grf
	$(PY) lab/benchmarks/bench_live.py
	$(PY) lab/benchmarks/bench_reprocess.py

# not in CI: 20 000 property-based streams, then two hours of 500 Hz running through both nodes at 5x
soak: venv
	RUNNING_LOAD_PROPERTY_EXAMPLES=20000 $(PY) -m pytest -q -p no:cacheprovider test/test_properties.py
	$(PY) lab/benchmarks/soak.py --hours 2 --rate 5

clean:
	rm -rf $(VENV) build install log *.egg-info
