# One Makefile: `make run` and `make test` create .venv when missing, install, then run.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: setup run test lint bench clean browser-deps

$(STAMP): pyproject.toml Makefile
	@test -x $(PY) || $(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch first and pinned: a bare dependency on torch would pull a multi-GB CUDA build.
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev,camera]'
	# mediapipe pulls opencv-contrib-python, whose cv2 (Qt, libGL) overwrites the headless one: put headless back.
	$(PY) -m pip install -q --no-deps --force-reinstall opencv-python-headless==5.1.0.95
	@touch $(STAMP)

setup: $(STAMP)

run: setup
	$(VENV)/bin/dexgen run

# The browser tests drive Debian's Chromium through Playwright (never `playwright install`: no browser downloads).
browser-deps:
	@test -x /usr/bin/chromium || { DEBIAN_FRONTEND=noninteractive apt-get update -qq && \
		DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium >/dev/null; }

# Lint first (ruff, pinned in the dev extra; config in pyproject.toml), then the suite.
lint: setup
	$(VENV)/bin/ruff check .

test: lint browser-deps
	$(PY) -m pytest -q

# The quick ones (teleop_app/benchmarks/); `dexgen bench all --json` runs every bench. Each exits 1 when it misses a
# stated target (its JSON's `missed` names it), so make stops there.
bench: setup
	$(VENV)/bin/dexgen bench sim --json
	$(VENV)/bin/dexgen bench bus --json

clean:
	rm -rf $(VENV) build *.egg-info
