# The two commands of a fresh machine (see README): `make run` and `make test`.
.PHONY: setup run test lint

setup:
	bash scripts/setup.sh

# Main job: the racing paper's default — online SAC next to the initial_tuned static
# configuration on the embedded IMS track (2 laps each, in parallel), then the comparison table;
# everything under outputs/demo
run: setup
	.venv/bin/adaptive-slam train -m experiment=racing_demo controller=sac,static \
		hydra/launcher=joblib hydra.sweep.dir=outputs/demo
	.venv/bin/adaptive-slam summarize outputs/demo

lint: setup
	.venv/bin/ruff check adaptive_slam modules trainers tests benchmarks
	.venv/bin/mypy

test: lint
	.venv/bin/python -m pytest -q
