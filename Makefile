# The two set-up commands of the README. Each creates or reuses .venv, installs the package
# with the versions pinned in constraints.txt, then does its job: `make demo` installs what the
# paper's example needs (the package and its runtime dependencies), `make test` adds the
# development extra (test, lint, docs and the reference tools the tests compare with).
PYTHON ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin
RUNTIME := $(VENV)/.ptsmc-runtime
DEV := $(VENV)/.ptsmc-dev

.PHONY: demo test lint docs clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(RUNTIME): pyproject.toml constraints.txt | $(BIN)/python
	$(BIN)/python -m pip install --quiet -c constraints.txt -e .
	touch $(RUNTIME)

$(DEV): pyproject.toml constraints.txt | $(BIN)/python
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[dev]"
	touch $(DEV) $(RUNTIME)

demo: $(RUNTIME)
	$(BIN)/ptsmc reproduce --out results/paper

# Every test, the slow ones too (a plain `pytest` deselects them: pyproject.toml).
test: $(DEV) lint
	$(BIN)/python -m pytest -q -m "slow or not slow"
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --quiet --site-dir .site

lint: $(DEV)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/pyright
	$(BIN)/lint-imports --no-cache

docs: $(DEV)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --site-dir .site

clean:
	rm -rf .site results .pytest_cache
