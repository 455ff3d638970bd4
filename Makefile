# kneebrace: make run | make test | make lint | make docs
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint docs venv clean bench experiments lock notebook

# Every install takes its versions from the lock file (constraints.txt); `make lock` refreshes it
# from what PyPI offers today (then run `make test` and commit both). The development venv has
# every extra: the product (app), the tests, the docs tools and the Dask cluster engine (cluster);
# `pip install kneebrace` alone is the science library (pyproject.toml).
LOCK := constraints.txt
EXTRAS := app,test,docs,cluster
PIP_VERSION := 26.3.1

$(STAMP): pyproject.toml $(LOCK)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip==$(PIP_VERSION)
	$(BIN)/pip install --quiet -c $(LOCK) -e '.[$(EXTRAS)]'
	touch $(STAMP)

venv: $(STAMP)

run: $(STAMP)
	$(BIN)/kneebrace serve --host 127.0.0.1 --port 8000

# The compiled kernel first (once, ~20 CPU-s on a clean clone, then loaded from its cache in
# about 0.3 s): the two test workers load it instead of each compiling it side by side.
test: $(STAMP)
	$(BIN)/python -m kneebrace.kernel
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup kneebrace tests

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

# The docs site (mkdocs.yml: docs/*.md and the API reference from the docstrings) into site/,
# offline; warnings are errors.
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --quiet --site-dir site

# Run the docs' notebook again and save its outputs (shown by the docs site as saved).
notebook: $(STAMP)
	$(BIN)/jupyter nbconvert --to notebook --execute --inplace examples/getting_started.ipynb

bench: $(STAMP)
	$(BIN)/kneebrace bench --json

experiments: $(STAMP)
	$(BIN)/kneebrace experiments --out results/

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache site dist

lock:
	rm -rf .lock-venv
	$(PYTHON) -m venv .lock-venv
	.lock-venv/bin/pip install --quiet --upgrade pip==$(PIP_VERSION)
	.lock-venv/bin/pip install --quiet -e '.[$(EXTRAS)]'
	( echo "# kneebrace lock file: exact versions for every install (make venv, CI, Dockerfile)."; \
	  echo "# Refresh with 'make lock' (resolves pyproject.toml against PyPI today)."; \
	  .lock-venv/bin/pip freeze --exclude-editable | grep -v '^-e ' ) > $(LOCK)
	rm -rf .lock-venv
