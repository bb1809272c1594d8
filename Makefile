# Everything a fresh machine needs: `make demo` and `make test` set up .venv themselves.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
TORCH_PIN := torch==2.13.0
STAMP  := $(VENV)/.installed

.PHONY: demo test test-fast lint format bench clean system-deps

demo: $(STAMP)
	$(VENV)/bin/mvio demo --out runs/demo

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(PY) -m pytest -q

# The quick loop while editing: every test not marked slow (docs/architecture.md, "Tests").
test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

bench: $(STAMP)
	$(PY) benchmarks/simulator.py
	$(PY) benchmarks/render.py

# Dr.Jit 1.5 needs LLVM >= 16 for its CPU backend (Debian 12 ships 15 by default);
# poppler-utils gives the independent PDF rasteriser the mask_fab tests use.
system-deps:
	@if ! ldconfig -p | grep -qE 'libLLVM(-|\.so\.)(1[6-9]|2[0-9])'; then \
	  if command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ]; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19 ; \
	  else echo "WARNING: LLVM >= 16 not found; install libllvm19 or set DRJIT_LIBLLVM_PATH" >&2; fi; fi
	@if ! command -v pdftoppm >/dev/null 2>&1; then \
	  if command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ]; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq poppler-utils ; \
	  else echo "WARNING: pdftoppm not found; PDF rasterisation tests will fail" >&2; fi; fi

$(STAMP): pyproject.toml | system-deps
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# The pinned CPU build first, so that the range in pyproject installs nothing more.
	$(PY) -m pip install -q $(TORCH_PIN)
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

clean:
	rm -rf $(VENV) runs .pytest_cache
