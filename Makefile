# The README's two commands: `make demo` and `make test`. Each creates .venv on first use
# from the pinned lock file; installing again is a no-op (the stamp is newer than the lock).
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: demo test install lint bench clean-venv

$(STAMP): requirements.lock pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check "pip==26.3"
	$(PY) -m pip install -q --disable-pip-version-check -r requirements.lock
	@# Both declare a second OpenCV build (and mediapipe jax): install them without their deps,
	@# which requirements.lock lists explicitly, so the headless OpenCV is the only cv2.
	$(PY) -m pip install -q --disable-pip-version-check --no-deps mediapipe==0.10.21 ultralytics==8.4.190
	$(PY) -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
	@touch $(STAMP)

install: $(STAMP)

# TEST_WORKERS=2 (`make test TEST_WORKERS=2`): two pytest-xdist workers, a whole test file each
# at a time (its module fixtures are set up once), the files with the most multi-process tests
# first (tests/conftest.py). Most of the suite waits on real processes and real-time scripts.
# The default stays one process (collection order) until a parallel run has been seen green on
# an otherwise idle two-core machine: the timing checks of the real-process tests must hold.
TEST_WORKERS ?= 0

test: $(STAMP)
	@bash scripts/ensure_chromium.sh || echo "chromium could not be installed: browser tests will be skipped"
	$(PY) -m pytest -q -ra -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder

demo: $(STAMP)
	$(VENV)/bin/teleop demo

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

bench: $(STAMP)
	$(PY) bench/transport.py
	$(PY) bench/transport_stages.py
	$(PY) bench/gnn.py
	$(PY) bench/robot.py
	$(PY) bench/perception.py
	$(PY) bench/recognition.py
	$(PY) bench/e2e.py

clean-venv:
	rm -rf $(VENV)
