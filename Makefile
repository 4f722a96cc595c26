# ndt2d_mapping: `make demo` and `make test` set up whatever is missing first.
SHELL := /bin/bash
ENV := source .build/env.sh &&

.PHONY: setup test test38 unit rostest demo benchmark soak experiments robustness clean help

help:
	@echo "make setup       install ROS 1 (if none), the venv and the catkin workspace"
	@echo "make demo        map a world headless: maps/<world>.yaml + .png and a summary"
	@echo "make test        every test: unit tests, then rostests; then again under Python 3.8 the tests"
	@echo "                 that need no ROS (when setup found a Python 3.8); ends with a summary of both"
	@echo "make test38      only that Python 3.8 run (docs/noetic.md)"
	@echo "make benchmark   print the speed and memory figures quoted in the README"
	@echo "make soak        memory over a long run: the demo in real time for SOAK_MINUTES (30), data_handle's"
	@echo "                 RSS against its map's own data, sampled every minute (SOAK_ARGS=--soak-interval 10)"
	@echo "make experiments regenerate docs/experiments.md (the thesis's experiments, scored)"
	@echo "make robustness  SLAM on ../shared/datasets x 10 seeds x odometry models (hours; ROB_ARGS=--quick)"

setup:
	@bash tools/setup.sh

# The second run: Python 3.8 (ROS Noetic's) in .build/venv38, which tools/setup.sh makes
# when it finds a Python 3.8.  It runs outside the ROS environment (no PYTHONPATH): the
# tests that need ROS skip themselves there (tests/conftest.py says why).
VENV38 := .build/venv38
RESULTS := .build/test-results
PYTEST38 := env -u PYTHONPATH -u LD_LIBRARY_PATH PATH="$(CURDIR)/$(VENV38)/bin:$(CURDIR)/scripts:$$PATH" \
	$(VENV38)/bin/python -m pytest tests -ra
HAVE38 := [ -x $(VENV38)/bin/python ] && [ -f $(VENV38)/.requirements-stamp ]
# "482 passed, 13 skipped in 80 s" (the counts that are not 0) from a pytest JUnit XML file.
COUNTS := python3 -c 'import sys, xml.etree.ElementTree as ET; root = ET.parse(sys.argv[1]).getroot(); \
	suite = root.find("testsuite") if root.tag == "testsuites" else root; n = {k: int(suite.get(k, 0)) for k in ("tests", "failures", "errors", "skipped")}; \
	counts = [(n["tests"] - n["failures"] - n["errors"] - n["skipped"], "passed"), (n["failures"], "failed"), (n["errors"], "errors"), (n["skipped"], "skipped")]; \
	print(", ".join("{} {}".format(v, k) for v, k in counts if v), "in {:.0f} s".format(float(suite.get("time", 0))))'

test: setup
	@mkdir -p $(RESULTS); rm -f $(RESULTS)/main.xml $(RESULTS)/py38.xml; status=0; \
	( $(ENV) python -m pytest tests -ra --junitxml=$(RESULTS)/main.xml ) || status=1; \
	main="$$($(ENV) python -c 'import sys; print("Python %d.%d, with ROS" % sys.version_info[:2])')"; \
	if $(HAVE38); then \
	  echo; echo "[test] again under Python 3.8 ($(VENV38), no ROS): the tests that need no ROS"; \
	  $(PYTEST38) --junitxml=$(RESULTS)/py38.xml || status=1; \
	fi; \
	echo; echo "[test] $$main: $$($(COUNTS) $(RESULTS)/main.xml 2>/dev/null || echo 'no result')"; \
	if $(HAVE38); then echo "[test] Python 3.8, without ROS: $$($(COUNTS) $(RESULTS)/py38.xml 2>/dev/null || echo 'no result')"; \
	else echo "[test] no second run under Python 3.8: no $(VENV38) (make setup said why)"; fi; \
	exit $$status

test38: setup
	@$(HAVE38) || { echo "[test] no $(VENV38): setup found no Python 3.8 (or the venv's python is 3.8 already)"; exit 1; }
	@$(PYTEST38)

unit: setup
	@$(ENV) python -m pytest tests -ra -m "not rostest"

rostest: setup
	@$(ENV) python -m pytest tests -ra -m rostest

demo: setup
	@$(ENV) python tools/demo.py $(DEMO_ARGS)

benchmark: setup
	@$(ENV) python scripts/benchmark $(BENCH_ARGS)

SOAK_MINUTES ?= 30
soak: setup
	@$(ENV) python scripts/benchmark --soak $(SOAK_MINUTES) $(SOAK_ARGS)

experiments: setup
	@$(ENV) python scripts/run_experiments $(EXP_ARGS)

robustness: setup
	@$(ENV) python scripts/robustness $(ROB_ARGS)

clean:
	rm -rf .build
