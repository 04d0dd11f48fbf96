# cotrainctl — the everyday commands. `make install` is idempotent; every target runs it first.
PY := .venv/bin/python
STORE ?= store

.PHONY: install quickstart test test-slow test-hour lint bench docs clean-store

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
		cotrainctl/runners/local.py cotrainctl/runners/base.py cotrainctl/tasks/execute.py \
		cotrainctl/runners/profile.py cotrainctl/tasks/base.py cotrainctl/tasks/registry.py

bench: install
	for b in bench/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done
	$(PY) bench/table.py

docs: install
	.venv/bin/cotrainctl schema -o docs/recipe.schema.json --docs docs/recipe-reference.md
