# Two commands set everything up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: install kernels test demo bench crossings lint terrains clean chromium

$(PY):
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

# The console's browser tests drive Debian chromium through Playwright (never `playwright install`).
chromium:
	@test -x /usr/bin/chromium || (apt-get update && apt-get install -y chromium)

# numba compiles the tick's kernels once into __pycache__ (tens of seconds on a fresh clone); every later
# process, the tests' many backends included, loads them from there
kernels: $(STAMP)
	$(PY) -c "import backend.control.controller, backend.world.sim"

test: $(STAMP) chromium kernels
	$(PY) -m pytest -q

demo: $(STAMP) kernels
	$(VENV)/bin/hexapod demo

bench: $(STAMP) kernels
	$(PY) bench/run.py
	$(PY) bench/service.py
	$(PY) bench/flood.py
	$(PY) bench/loop.py
	$(PY) bench/upload.py
	$(PY) bench/plan_ahead.py
	$(PY) bench/recording.py

# every bundled terrain in auto from three starts (~10 min on two cores): bench/crossings.json
crossings: $(STAMP)
	$(PY) bench/crossings.py

terrains: $(STAMP)
	$(PY) -m backend.perception.samples --out static/terrains

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
