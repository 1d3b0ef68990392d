# The two commands a newcomer runs first: `make demo`, then `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench samples screenshots meshes clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test,bench,viewer]'
	touch $(STAMP)

# Simulate the paper's bookshelf, locate its tags, show them: the native Rerun viewer
# where there is a display, else a saved .rrd and the web viewer on 127.0.0.1.
demo: $(STAMP)
	$(BIN)/antspin simulate paper-2d --seed 1 --out .demo/paper-2d
	$(BIN)/antspin locate .demo/paper-2d
	@echo
	@echo "The interactive studio: $(BIN)/antspin studio   (then open http://127.0.0.1:8080/)"
	@echo
ifneq ($(strip $(DISPLAY)$(WAYLAND_DISPLAY)),)
	$(BIN)/antspin view .demo/paper-2d
else
	$(BIN)/antspin view .demo/paper-2d --save .demo/paper-2d.rrd
	$(BIN)/antspin view .demo/paper-2d --serve
endif

# Four workers on any machine. The device tests (marked realtime) wait on real time, not on
# a core: they run after the rest, so no CPU-heavy test starves their timing.
# loadgroup: the tests marked xdist_group (the browser's) share one worker.
test: $(STAMP)
	$(BIN)/ruff check antspin app tests scripts
	$(BIN)/pytest -n 4 --dist loadgroup -m "not realtime"
	$(BIN)/pytest -n 4 -m realtime

lint: $(STAMP)
	$(BIN)/ruff check antspin app tests scripts

bench: $(STAMP)
	$(BIN)/antspin bench all
	$(BIN)/python scripts/readme_figures.py

screenshots: $(STAMP)
	$(BIN)/python scripts/screenshots.py

meshes: $(STAMP)
	$(BIN)/python scripts/make_meshes.py

samples: $(STAMP)
	$(BIN)/python scripts/make_samples.py

clean:
	rm -rf $(VENV) .demo .pytest_cache build *.egg-info
