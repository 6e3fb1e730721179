# Two commands for a fresh machine (see README): `make render`, then `make test`.
# Each creates the virtual environment on first use and reinstalls when pyproject.toml changes.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: render test docs lint bench textures clean

$(STAMP): pyproject.toml setup.py nmcompare/core/_tangent_kernels.c
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

render: $(STAMP)
	$(BIN)/nmcompare render cube --out out

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/pytest -q

docs: $(STAMP)
	$(BIN)/mkdocs build --strict

# One table: each performance target against its limit (benchmarks/bench_targets.py).
# MIKKTSPACE_C=path/to/mikktspace.c (mmikk/MikkTSpace, not shipped) adds the ratios to C.
bench: $(STAMP)
	$(BIN)/python benchmarks/bench_targets.py $(if $(MIKKTSPACE_C),--c-source $(MIKKTSPACE_C))

textures: $(STAMP)
	$(BIN)/python res/make_textures.py

clean:
	rm -rf out site .pytest_cache
