# kneebrace: make run | make test | make lint
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint venv clean bench experiments lock

# Every install takes its versions from the lock file (constraints.txt); `make lock` refreshes it
# from what PyPI offers today (then run `make test` and commit both).
LOCK := constraints.txt
PIP_VERSION := 26.3.1

$(STAMP): pyproject.toml $(LOCK)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip==$(PIP_VERSION)
	$(BIN)/pip install --quiet -c $(LOCK) -e '.[test]'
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

bench: $(STAMP)
	$(BIN)/kneebrace bench --json

experiments: $(STAMP)
	$(BIN)/kneebrace experiments --out results/

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache

lock:
	rm -rf .lock-venv
	$(PYTHON) -m venv .lock-venv
	.lock-venv/bin/pip install --quiet --upgrade pip==$(PIP_VERSION)
	.lock-venv/bin/pip install --quiet -e '.[test]'
	( echo "# kneebrace lock file: exact versions for every install (make venv, CI, Dockerfile)."; \
	  echo "# Refresh with 'make lock' (resolves pyproject.toml against PyPI today)."; \
	  .lock-venv/bin/pip freeze --exclude-editable | grep -v '^-e ' ) > $(LOCK)
	rm -rf .lock-venv
