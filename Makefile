# The two commands a newcomer runs first: `make demo`, then `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench samples clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/antspin locate captures/paper-2d-sample

test: $(STAMP)
	$(BIN)/ruff check antspin app tests scripts
	$(BIN)/pytest

lint: $(STAMP)
	$(BIN)/ruff check antspin app tests scripts

bench: $(STAMP)
	$(BIN)/python -m app.bench

samples: $(STAMP)
	$(BIN)/python scripts/make_samples.py

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
