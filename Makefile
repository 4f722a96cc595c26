# ndt2d_mapping: `make demo` and `make test` set up whatever is missing first.
SHELL := /bin/bash
ENV := source .build/env.sh &&

.PHONY: setup test unit rostest demo benchmark experiments clean help

help:
	@echo "make setup       install ROS 1 (if none), the venv and the catkin workspace"
	@echo "make demo        map a world headless: maps/<world>.yaml + .png and a summary"
	@echo "make test        every test: unit tests, then rostests; ends with a pytest summary"
	@echo "make benchmark   print the speed and memory figures quoted in the README"
	@echo "make experiments regenerate docs/experiments.md (the thesis's experiments, scored)"

setup:
	@bash tools/setup.sh

test: setup
	@$(ENV) python -m pytest tests -ra

unit: setup
	@$(ENV) python -m pytest tests -ra -m "not rostest"

rostest: setup
	@$(ENV) python -m pytest tests -ra -m rostest

demo: setup
	@$(ENV) python tools/demo.py $(DEMO_ARGS)

benchmark: setup
	@$(ENV) python scripts/benchmark $(BENCH_ARGS)

experiments: setup
	@$(ENV) python scripts/run_experiments $(EXP_ARGS)

clean:
	rm -rf .build
