# The two commands of the README. Each sets up what is missing first.
PY := .venv/bin/python

.PHONY: setup demo test lint bench

setup:
	@bash scripts/setup.sh

demo: setup
	$(PY) -m dcur_ros.cli demo

test: setup
	$(PY) -m pytest -q -n 3 --dist loadfile --no-loadscope-reorder tests

lint: setup
	.venv/bin/ruff check dcur_ros nodes tests benchmarks

bench: setup
	$(PY) benchmarks/bench_td3_update.py
	$(PY) benchmarks/bench_bag_loader.py
