# e2depth_ros: two commands for a new clone, `make demo` and `make test`.
# Every target runs `make setup` first; it does nothing when .venv is up to date.

PYTHON ?= python3
VENV ?= .venv
TESTS ?= test
PYTEST_ARGS ?=
SETUP_ARGS ?=
VPY := $(VENV)/bin/python

.PHONY: help setup test demo lint clean

help:
	@echo "make setup   create/update $(VENV): torch, ROS 2 wheels, interface packages, e2depth_ros (editable)"
	@echo "            (SETUP_ARGS=--force reruns every step; see python3 scripts/setup_env.py --help)"
	@echo "make demo    setup, then the built-in end-to-end demo (e2depth demo)"
	@echo "make test    setup, then pytest over test/ (TESTS=test/setup to narrow, PYTEST_ARGS=... for options)"
	@echo "make lint    setup, then ruff check"
	@echo "make clean   remove build/ (the cmake trees and setup logs; .venv stays)"

setup:
	@$(PYTHON) scripts/setup_env.py --venv $(VENV) $(SETUP_ARGS)

test: setup
	@$(VPY) -m pytest $(TESTS) $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests" >&2; fi; exit $$rc

demo: setup
	$(VENV)/bin/e2depth demo

lint: setup
	$(VENV)/bin/ruff check .

clean:
	rm -rf build
