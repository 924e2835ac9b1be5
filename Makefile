# Bootstraps a project-local virtual environment (.venv) and runs the two README commands.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed
# the torch the tests run with (CPU build)
TORCH := torch==2.13.0

.PHONY: setup test test-slow run lint
setup: $(STAMP)

$(STAMP): pyproject.toml
	@command -v apt-get >/dev/null && ! ldconfig -p | grep -q libusb-1.0 && \
		{ apt-get update -qq && apt-get install -y -qq libusb-1.0-0 libgomp1; } || true
	test -d $(VENV) || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q --upgrade pip
	# torch first and pinned: a CPU build lies on disk; an unpinned torch pulls a multi-GB CUDA build.
	# The package accepts torch>=2.4,<3 (pyproject.toml); setup and CI test this one, kept pinned below too.
	$(VENV)/bin/pip install -q $(TORCH)
	$(VENV)/bin/pip install -q -e '.[dev]' $(TORCH)
	touch $(STAMP)

# more pytest options through PYTEST_ARGS, e.g. `make test PYTEST_ARGS=--durations=20`
test: setup
	$(VENV)/bin/python -m pytest -q $(PYTEST_ARGS)

# the long end-to-end and multi-process tests (minutes each)
test-slow: setup
	$(VENV)/bin/python -m pytest -q -m slow $(PYTEST_ARGS)

run: setup
	$(VENV)/bin/python run.py

lint: setup
	$(VENV)/bin/ruff check . && $(VENV)/bin/ruff format --check .
