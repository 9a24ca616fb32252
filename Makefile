# Two commands do everything on a fresh machine:
#   make reproduce   - install into .venv and run `ehakit reproduce` (the paper's comparison)
#   make test        - install into .venv; ruff, the import-layer contract, the type check
#                      and the test suite (the documentation site's build included)
# and: make docs (the site, strict, into site/), make dist (sdist and wheel into dist/).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: reproduce test docs dist bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test,bench,dask,rl,rig,docs]'
	touch $(STAMP)

reproduce: $(STAMP)
	$(BIN)/ehakit reproduce --out results --force

test: $(STAMP)
	bash scripts/ensure-chromium.sh
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	$(BIN)/mypy
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

docs: $(STAMP)
	$(BIN)/mkdocs build --strict --site-dir site

dist: $(STAMP)
	$(BIN)/python -m build --outdir dist .

bench: $(STAMP)
	$(BIN)/python benchmarks/run.py

clean:
	rm -rf $(VENV) results site dist
