# ergorig — the two commands a newcomer runs: `make demo` and `make test`.
# Each creates .venv and installs the project (with its dev tools) when missing.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
DURATION ?= 20
PORT     ?= 7447
SOURCES  := ergorig batch harness discovery_service reports rig daq calibration \
            emulator_control study pipeline sim_hw contract benchmarks

.PHONY: demo test test-slow test-loaded lint types imports browser bytecode pytest bench bench-pytest soak reproduce clean

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "ergorig needs Python >= 3.11"'
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@# uv installs the same packages as pip from the same index, about four times faster
	@# (docs/performance.md); pip does it when uv cannot be had.
	@# Compiled to bytecode at install, as pip does by default and uv on request: where
	@# PYTHONDONTWRITEBYTECODE is set, nothing is ever cached otherwise, and every
	@# process the suite starts compiles numpy, scipy and matplotlib again.
	$(BIN)/python -m pip install -q --disable-pip-version-check uv && \
	  $(BIN)/python -m uv pip install -q --compile-bytecode --python $(BIN)/python -e '.[dev]' || \
	  $(BIN)/python -m pip install -q --disable-pip-version-check -e '.[dev]'
	touch $(STAMP)

# The project's own bytecode, before the tests start their processes (a stale file is
# recompiled in memory, never used: Python checks each source's time).
bytecode: $(STAMP)
	@$(BIN)/python -m compileall -q -j 0 $(SOURCES) tests > /dev/null

# `make demo PORT=7457` when 7447 is taken (another daemon, a Zenoh router).
demo: $(STAMP)
	@$(BIN)/ergorig virtual-rig --duration $(DURATION) --out recordings \
	  --zenoh-listen tcp/127.0.0.1:$(PORT) || { rc=$$?; \
	  [ $$rc -eq 3 ] && echo "make demo: could it listen on port $(PORT)? try: make demo PORT=7457" >&2; \
	  exit $$rc; }

lint: $(STAMP)
	$(BIN)/ruff check .

types: $(STAMP)
	$(BIN)/mypy

imports: $(STAMP)
	$(BIN)/lint-imports

# The fast tier: every test but the long end-to-end runs (marker `slow`), in minutes.
pytest: $(STAMP) bytecode
	$(BIN)/pytest -m "not slow"

# mypy (half a minute of one core) runs beside the tests, which leave a core idle
# while they wait on processes and ports; its verdict is printed after theirs and
# either failing fails `make test` (docs/performance.md, "The test suite").
test: lint imports browser bytecode $(STAMP)
	@log=$$(mktemp); $(BIN)/mypy > $$log 2>&1 & m=$$!; \
	  trap 'kill $$m 2>/dev/null; rm -f $$log' EXIT INT TERM; \
	  $(BIN)/pytest -m "not slow"; rc=$$?; \
	  wait $$m; mrc=$$?; echo "mypy:"; cat $$log; \
	  [ $$rc -eq 0 ] && [ $$mrc -eq 0 ]

# The second tier: the long end-to-end runs (whole calibrations and studies,
# reproduce, discovery over seeded scenarios, active discovery).  CI runs both.
test-slow: $(STAMP) browser bytecode
	$(BIN)/pytest -m slow

# The suite beside two busy loops, as on a shared, loaded machine: it must pass
# there too (readiness waits, no wall-time bounds).  The loops stop with it.
test-loaded: $(STAMP)
	@yes > /dev/null & a=$$!; yes > /dev/null & b=$$!; \
	  trap 'kill $$a $$b 2>/dev/null' EXIT INT TERM; \
	  $(MAKE) test

# The rider-display test drives a real headless Chromium from the distribution's
# packages.  Installed here when possible (root and apt); otherwise that one test skips.
browser:
	@command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing chromium (apt) for the rider-display test"; \
	    DEBIAN_FRONTEND=noninteractive timeout 600 apt-get install -y -q chromium >/dev/null 2>&1 || \
	    { timeout 300 apt-get update -qq >/dev/null 2>&1 && \
	      DEBIAN_FRONTEND=noninteractive timeout 600 apt-get install -y -q chromium >/dev/null 2>&1; } || \
	    echo "note: could not install chromium; the rider-display test will be skipped"; \
	  else echo "note: no chromium and no root apt; the rider-display test will be skipped"; fi; }

bench: $(STAMP)
	$(BIN)/ergorig bench

# The same phases under pytest-benchmark (its JSON keeps a history: --benchmark-autosave).
bench-pytest: $(STAMP)
	$(BIN)/python -m pip install -q --disable-pip-version-check 'pytest-benchmark>=4'
	$(BIN)/python -m pytest benchmarks/bench_daemon.py -n 0 --benchmark-only

soak: $(STAMP)
	$(BIN)/python -m benchmarks.soak --minutes $${MINUTES:-30} --json

reproduce: $(STAMP)
	$(BIN)/ergorig reproduce --report out/reproduce; rc=$$?; \
	  cp out/reproduce/paper-vs-project.md docs/reproduce-results.md && exit $$rc

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache .hypothesis
