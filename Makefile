# make run   — set up .venv if needed and start the console on the simulated rig
#              (http://127.0.0.1:8000; ARGS='--port 8001' etc. are passed on)
# make test  — set up .venv if needed, run the linters, the type checker, the import
#              contracts (pyproject.toml [tool.importlinter]) and the whole suite
# make lock  — re-pin requirements/*.lock to the versions installed in .venv (the tested ones)
#
# Both install the pinned versions of requirements/*.lock, then this checkout (editable,
# no dependencies): `run` only what the console needs, `test` the test extras too.

PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
RUN_STAMP := $(VENV)/.runtime-stamp
PYTEST_ARGS ?=
ARGS ?=

.PHONY: run test lint format clean vendor lock

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(RUN_STAMP): pyproject.toml requirements/runtime.lock | $(BIN)/python
	$(BIN)/python -m pip install --quiet -r requirements/runtime.lock
	$(BIN)/python -m pip install --quiet --no-deps -e .
	touch $(RUN_STAMP)

$(STAMP): pyproject.toml requirements/test.lock requirements/basler.lock | $(BIN)/python
	$(BIN)/python -m pip install --quiet -r requirements/test.lock -r requirements/basler.lock
	$(BIN)/python -m pip install --quiet --no-deps -e .
	touch $(STAMP) $(RUN_STAMP)

run: $(RUN_STAMP)
	$(BIN)/csm-console serve $(ARGS)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/lint-imports

test: lint
	$(BIN)/python -m pytest $(PYTEST_ARGS)

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

# uv resolves pyproject.toml for every platform (--universal), constrained to what .venv
# holds, so that the locks name the versions the suite ran with
lock: $(STAMP)
	$(BIN)/python -m pip install --quiet 'uv>=0.5,<1'
	$(BIN)/python -m pip freeze --exclude-editable | grep -v '^uv==' > $(VENV)/tested.txt
	$(BIN)/uv pip compile pyproject.toml --universal --python-version 3.11 --quiet \
	  --annotation-style line -c $(VENV)/tested.txt -o requirements/runtime.lock
	$(BIN)/uv pip compile pyproject.toml --universal --python-version 3.11 --quiet \
	  --annotation-style line -c $(VENV)/tested.txt --extra test --extra mujoco -o requirements/test.lock
	sed -i 's|, -c $(VENV)/tested.txt||; s|  # via -c $(VENV)/tested.txt$$||; s|  # via -c $(VENV)/tested.txt, |  # via |' requirements/*.lock

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache .hypothesis

# Refresh the vendored browser libraries (frontend/vendor) from the npm registry.
vendor:
	cd frontend && npm ci --ignore-scripts
	cp frontend/node_modules/uplot/dist/uPlot.iife.min.js frontend/node_modules/uplot/dist/uPlot.min.css frontend/vendor/
	cp frontend/node_modules/swagger-ui-dist/swagger-ui-bundle.js frontend/node_modules/swagger-ui-dist/swagger-ui.css frontend/node_modules/swagger-ui-dist/favicon-32x32.png frontend/vendor/
	rm -rf frontend/node_modules
