# The two entry points of README.md: `make up` (run the platform here) and `make test`.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: up test lint system-deps clean

# Re-install when the dependencies or the set of packages change (editable installs map packages).
$(STAMP): pyproject.toml $(wildcard */__init__.py operator/*/__init__.py)
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[test]"
	touch $(STAMP)

# Browser-test helpers from npm (package.json: iwer, the WebXR emulator the headset test injects).
NODE_STAMP := node_modules/.installed
$(NODE_STAMP): package.json package-lock.json
	npm ci --no-audit --no-fund --loglevel=error
	touch $(NODE_STAMP)

system-deps:
	./scripts/install-system-deps.sh

up: system-deps $(STAMP)
	$(VENV)/bin/cobalt up $(ARGS)

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/lint-imports
	$(VENV)/bin/mypy

test: system-deps $(STAMP) $(NODE_STAMP) lint
	$(VENV)/bin/pytest -q --durations=30 $(PYTEST_ARGS)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
