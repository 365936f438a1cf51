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

test: $(STAMP)
	@bash scripts/ensure_chromium.sh || echo "chromium could not be installed: browser tests will be skipped"
	$(PY) -m pytest -q -ra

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
