# The two commands of a fresh machine (see README): `make run` and `make test`.
.PHONY: setup run test lint

setup:
	bash scripts/setup.sh

# Main job: the 2D ICP SLAM on the embedded simulated room + hallway, outputs under outputs/demo
run: setup
	.venv/bin/adaptive-slam slam2d --log sim:hallway --reference log --out outputs/demo

lint: setup
	.venv/bin/ruff check adaptive_slam modules trainers tests benchmarks
	.venv/bin/mypy

test: lint
	.venv/bin/python -m pytest -q
