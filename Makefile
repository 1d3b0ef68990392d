# The two commands a newcomer runs first: `make demo`, then `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench samples clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test,bench]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/antspin simulate paper-2d --seed 1 --out .demo/paper-2d
	$(BIN)/antspin locate .demo/paper-2d

test: $(STAMP)
	$(BIN)/ruff check antspin app tests scripts
	$(BIN)/pytest

lint: $(STAMP)
	$(BIN)/ruff check antspin app tests scripts

bench: $(STAMP)
	$(BIN)/antspin bench all

samples: $(STAMP)
	$(BIN)/python scripts/make_samples.py

clean:
	rm -rf $(VENV) .demo .pytest_cache build *.egg-info
