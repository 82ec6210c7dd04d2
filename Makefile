# Every target sets itself up: `make test` on a fresh clone creates .venv and installs first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
# The CPU build of torch; an unpinned torch pulls a multi-GB CUDA build.
TORCH := torch==2.13.0
STAMP := $(VENV)/.installed

.PHONY: install test test-slow lint format demo bench clean chromium

install: $(STAMP)

$(STAMP): setup.cfg pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet "$(TORCH)" -e ".[dev,ray]"
	touch $(STAMP)

test: $(STAMP) chromium
	$(BIN)/python -m pytest -q -rs -n 2 --dist loadfile

# Headless Chromium for the 3D replay page's browser tests: Debian's package, installed where it
# is missing and apt-get and root are at hand; otherwise those tests skip and say why.
chromium:
	@if command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
		echo "installing chromium (apt-get) for the browser tests"; \
		(apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium) >/dev/null \
			|| echo "chromium: apt-get install failed; the browser tests will skip"; \
	else echo "chromium: not installed, and installing it needs apt-get and root; the browser tests will skip"; fi

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

# The main job on a built-in default: Wobbles zones A and B (45 k env steps, the built-in
# curriculum of --zone A,B; DEMO_STEPS=N for another budget), a replay GIF and the paper's
# figures, then best.pt (picked by validation) beside the reactive and random baselines on 200
# held-out episodes of zone B, whose short walls the reactive baseline (it follows the gap)
# never passes.
# All under runs/demo/.
DEMO := runs/demo
DEMO_STEPS ?=
demo: $(STAMP)
	rm -rf $(DEMO)
	$(BIN)/quaddqn train --arena wobbles --zone A,B $(if $(DEMO_STEPS),--steps $(DEMO_STEPS)) --run-dir $(DEMO)/train
	$(BIN)/quaddqn replay $(DEMO)/train --zone B --out $(DEMO)/episode.gif
	$(BIN)/quaddqn plot $(DEMO)/train --out $(DEMO)/plots
	$(BIN)/quaddqn arena show wobbles --out $(DEMO)/wobbles.png
	$(BIN)/quaddqn eval $(DEMO)/train --zone B --episodes 200 --baselines --json $(DEMO)/eval.json
	@echo "replay: $(DEMO)/episode.gif   plots: $(DEMO)/plots/   map: $(DEMO)/wobbles.png"

bench: $(STAMP)
	$(BIN)/quaddqn bench render --json runs/bench/render.json
	$(BIN)/quaddqn bench physics --json runs/bench/physics.json
	$(BIN)/quaddqn bench env --json runs/bench/env.json
	$(BIN)/quaddqn bench train --json runs/bench/train.json

clean:
	rm -rf $(VENV) runs .pytest_cache
