# Quick start: `make run` (station + built-in simulator on 127.0.0.1:8000) and `make test`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: install install-prod test lint bench run browser node-opcua clean soak

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

# A line PC (docs/deploy.md): the runtime dependencies only, no test tools, into .venv of
# this checkout (editable: the settings find config/ next to the code). Then install
# deploy/lfinspect-station.service as docs/deploy.md says.
install-prod:
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e .

# Chromium for the dashboard's browser tests comes from Debian; the tests skip
# with a clear message where it cannot be installed.
browser:
	@command -v chromium >/dev/null 2>&1 || ( (apt-get update -qq && apt-get install -y -qq chromium) >/dev/null 2>&1 \
	  || echo "note: could not install chromium; browser tests will be skipped" )

# node-opcua's client, an independent OPC UA stack, for tests/line/test_interop_node_opcua.py
# (installed from the npm registry into a local folder; the test skips where npm cannot).
NODE_OPCUA_DIR ?= .cache/node-opcua
node-opcua:
	@test -f $(NODE_OPCUA_DIR)/node_modules/node-opcua-client/package.json \
	  || ( command -v npm >/dev/null 2>&1 && mkdir -p $(NODE_OPCUA_DIR) \
	       && npm install -s --no-audit --no-fund --prefix $(NODE_OPCUA_DIR) node-opcua-client@2 ) \
	  || echo "note: could not install node-opcua-client; its interop test will be skipped"

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/lint-imports
	$(VENV)/bin/mypy

test: $(STAMP) browser node-opcua lint
	NODE_OPCUA_DIR=$(abspath $(NODE_OPCUA_DIR)) $(PY) -m pytest

bench: $(STAMP)
	$(PY) -m bench

# Reliability soak (not part of `make test`): real `station serve`, kill -9 cycles, seeded
# device faults, a flaky webhook receiver. Reduced: make soak SOAK_ARGS="--jobs 500 --cycles 5"
SOAK_ARGS ?= --jobs 5000 --cycles 20
soak: $(STAMP)
	$(PY) -m bench.soak $(SOAK_ARGS)

run: $(STAMP)
	$(VENV)/bin/station serve --host 127.0.0.1 --port 8000

clean:
	rm -rf $(VENV) var .pytest_cache
