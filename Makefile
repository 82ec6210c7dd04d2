# Every target sets itself up: `make test` on a fresh clone creates .venv and installs first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
# The CPU build of torch; an unpinned torch pulls a multi-GB CUDA build.
TORCH := torch==2.13.0
STAMP := $(VENV)/.installed

.PHONY: install test test-slow lint format demo bench clean

install: $(STAMP)

$(STAMP): setup.cfg pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet "$(TORCH)" -e ".[dev]"
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

# The main job on a built-in default: a short training on Wobbles zone A, then its evaluation
# beside the reactive baseline, a replay and the paper's figures, all under runs/demo/. It
# evaluates best.pt, the network that training's greedy validation episodes picked.
DEMO := runs/demo
demo: $(STAMP)
	rm -rf $(DEMO)/train
	$(BIN)/quaddqn train --arena wobbles --zone A --episodes $(DEMO_EPISODES) --run-dir $(DEMO)/train
	$(BIN)/quaddqn eval $(DEMO)/train/best.pt --episodes 200 --json $(DEMO)/eval.json
	$(BIN)/quaddqn eval --policy reactive --arena wobbles --zone A --episodes 200 --json $(DEMO)/reactive.json
	$(BIN)/quaddqn replay $(DEMO)/train/best.pt --out $(DEMO)/episode.gif
	$(BIN)/quaddqn plot $(DEMO)/train --out $(DEMO)/plots
	$(BIN)/quaddqn arena show wobbles --out $(DEMO)/wobbles.png

DEMO_EPISODES ?= 400

bench: $(STAMP)
	$(BIN)/quaddqn bench render --json runs/bench/render.json
	$(BIN)/quaddqn bench physics --json runs/bench/physics.json
	$(BIN)/quaddqn bench env --json runs/bench/env.json
	$(BIN)/quaddqn bench train --json runs/bench/train.json

clean:
	rm -rf $(VENV) runs .pytest_cache
