# ehcli: `make run` and `make test` set everything up on a fresh machine.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: run test test-template bench lint docs paper tune-paper tune-beyond setup clean fuzz

setup: $(STAMP)

# the venv, the project and its built-in plugins (a distribution of their own); then
# numba's cache filled with what the shipped experiments run (about two minutes, once)
$(STAMP): pyproject.toml plugins/ehcli-builtin/pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check \
		-e '.[dev]' -e plugins/ehcli-builtin
	$(BIN)/python tools/warm_numba_cache.py
	@touch $(STAMP)

run: $(STAMP)
	$(BIN)/ehcli run experiments/paper/fig14-c2.toml --plot

# on two processes (pytest-xdist): the suite is mostly single-threaded Python and subprocesses
test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2

# the plugin template, installed from its folder like a third-party plugin (CI runs this)
test-template: $(STAMP)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e plugins/ehcli-plugin-template
	$(BIN)/python -m pytest -q plugins/ehcli-plugin-template/tests

# every generated bad experiment file and recording through the CLI (make test runs 100)
fuzz: $(STAMP)
	$(BIN)/python tools/fuzz.py

bench: $(STAMP)
	$(BIN)/python bench/bench.py

# docs/friction.md, docs/replay.md and their figures; the sweep figures of docs/sweeps/
docs: $(STAMP)
	$(BIN)/python tools/docs_friction.py
	$(BIN)/python tools/docs_replay.py
	$(BIN)/python tools/docs_sweeps.py

# every experiment of experiments/paper, docs/paper/*.png and docs/paper/RESULTS.md
paper: $(STAMP)
	$(BIN)/python tools/paper.py

# format check, lint, type check and the layers' import rules (CI runs it; so does pre-commit)
lint: $(STAMP)
	$(BIN)/ruff format --check ehcli plugins tests bench tools
	$(BIN)/ruff check ehcli plugins tests bench tools
	$(BIN)/mypy
	$(BIN)/python -m pytest -q -p no:cacheprovider tests/test_layers.py

clean:
	rm -rf $(VENV) results .pytest_cache

# re-tune every experiment of experiments/paper by CMA-ES and write the gains back into it
tune-paper: $(STAMP)
	for f in experiments/paper/tune/*.toml; do $(BIN)/ehcli tune $$f --apply --jobs 2 || exit 1; done

# the anticipating friction feedforward beyond the paper (experiments/beyond), tuned the same way
tune-beyond: $(STAMP)
	for f in experiments/beyond/tune/*.toml; do $(BIN)/ehcli tune $$f --apply --jobs 2 || exit 1; done
