# ergorig — the two commands a newcomer runs: `make demo` and `make test`.
# Each creates .venv and installs the project (with its dev tools) when missing.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
DURATION ?= 20

.PHONY: demo test lint types imports pytest bench soak reproduce clean

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "ergorig needs Python >= 3.11"'
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --disable-pip-version-check --upgrade pip
	$(BIN)/python -m pip install -q --disable-pip-version-check -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/ergorig virtual-rig --duration $(DURATION) --out recordings

lint: $(STAMP)
	$(BIN)/ruff check .

types: $(STAMP)
	$(BIN)/mypy

imports: $(STAMP)
	$(BIN)/lint-imports

pytest: $(STAMP)
	$(BIN)/pytest

test: lint types imports pytest

bench: $(STAMP)
	$(BIN)/ergorig bench

soak: $(STAMP)
	$(BIN)/python -m benchmarks.soak --minutes $${MINUTES:-30} --json

reproduce: $(STAMP)
	$(BIN)/ergorig reproduce --report out/reproduce

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache .hypothesis
