# Quick start: `make demo` and `make test` each create .venv when missing and install the project.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: test demo lint format typecheck bench clean

# uv installs the same resolution as pip in a fraction of the time (8 s against 48 s here,
# cold caches); where uv cannot be had or fails, pip does the install.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@echo "installing youbot-hil and its dependencies into $(VENV) ..."
	if $(BIN)/python -m pip install --quiet --disable-pip-version-check 'uv>=0.4' 2>/dev/null \
	  && $(BIN)/uv pip install --quiet --python $(BIN)/python -e '.[dev]'; then :; else \
	  echo "uv unavailable: installing with pip"; \
	  $(BIN)/python -m pip install --quiet --upgrade pip \
	  && $(BIN)/python -m pip install --quiet -e '.[dev]'; fi
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/python -m pytest -q

demo: $(STAMP)
	$(BIN)/youbot-hil demo --json out/demo.json --plot out/demo.png

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: $(STAMP)
	$(BIN)/youbot-hil bench driver

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
