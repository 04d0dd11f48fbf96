# cotrainctl — the everyday commands. `make install` is idempotent; every target runs it first.
PY := .venv/bin/python
STORE ?= store

.PHONY: install quickstart test test-slow test-hour lint bench docs docs-figures clean-store

install: .venv/.installed

.venv/.installed: pyproject.toml scripts/install.sh
	bash scripts/install.sh
	touch $@

## Install, then run the quickstart study on the embedded store and print where the report is.
quickstart: install
	.venv/bin/cotrainctl run recipes/quickstart.yaml --store $(STORE)
	.venv/bin/cotrainctl report quickstart --store $(STORE)

## Install, then run the default test suite (fast: no Slurm, no GPU, no slow checks).
test: install
	$(PY) -m pytest -q

## The long checks (minutes each): real domain tasks end to end.
test-slow: install
	$(PY) -m pytest -q -m 'slow and not hour'

## The pixel learning check (about 40 minutes on 2 cores).
test-hour: install
	$(PY) -m pytest -q -m hour

lint: install
	.venv/bin/ruff check cotrainctl tests bench
	.venv/bin/mypy cotrainctl/recipe cotrainctl/plan cotrainctl/store cotrainctl/runners/coordinator.py \
		cotrainctl/runners/coordinator_state.py cotrainctl/runners/coordinator_records.py \
		cotrainctl/runners/claiming.py cotrainctl/runners/launching.py cotrainctl/runners/leases.py \
		cotrainctl/runners/outcomes.py \
		cotrainctl/runners/local.py cotrainctl/runners/base.py cotrainctl/tasks/execute.py \
		cotrainctl/runners/profile.py cotrainctl/runners/process.py cotrainctl/runners/faults.py \
		cotrainctl/tasks/base.py cotrainctl/tasks/registry.py cotrainctl/roles.py \
		cotrainctl/settings cotrainctl/train/config.py cotrainctl/train/memory.py

bench: install
	for b in bench/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done
	$(PY) bench/table.py

docs: install
	.venv/bin/cotrainctl schema -o docs/recipe.schema.json --docs docs/recipe-reference.md

## Rerun every study README and docs quote (hours on 2 cores: the quickstart ~19 min, the state
## check, the pixel check ~40 min, the pixel quickstart ~1.5 h, the CPU-scale study ~1 h) into
## one store, then rewrite the generated figure blocks with the commit they ran on.
DOCS_STORE ?= store-docs
DOCS_RECIPES ?= recipes/quickstart.yaml recipes/checks/state_learning.yaml \
	recipes/checks/pixel_learning.yaml recipes/quickstart_pixels.yaml recipes/cpu_scaling.yaml
docs-figures: install
	for r in $(DOCS_RECIPES); do .venv/bin/cotrainctl run $$r --store $(DOCS_STORE) || exit 1; done
	$(PY) scripts/docs_figures.py --store $(DOCS_STORE)
