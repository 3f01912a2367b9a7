# Two entry points for a fresh machine: `make serve` and `make test`.
# Both bootstrap .venv from nothing (python3 -m venv + pip install -e .[dev]) first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export WARP_CACHE_PATH := $(CURDIR)/.warp_cache
HOST ?= 127.0.0.1
PORT ?= 8000

.PHONY: venv serve serve-ray test mutants lint bench bench-service bench-ray clean

$(STAMP): pyproject.toml clients/python/pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	$(BIN)/python -m pip install -q -e clients/python
	touch $(STAMP)

venv: $(STAMP)

serve: $(STAMP)
	$(BIN)/gabortex-server --host $(HOST) --port $(PORT)

test: $(STAMP)
	$(BIN)/ruff check .
	@command -v chromium >/dev/null && command -v chromedriver >/dev/null || echo \
	  "make test: SKIPPING the browser tests (tests/ui): no chromium/chromedriver here" \
	  "(apt-get install -y chromium chromium-driver; .ci/run does this as root)"
	$(BIN)/python -m pytest -q

# named bugs put back one at a time in a scratch copy; fails when the tests miss one
mutants: $(STAMP)
	$(BIN)/python tests/mutation/run_mutants.py

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_noise.py

bench-service: $(STAMP)
	$(BIN)/python benchmarks/bench_service_memory.py

# requests/s through Ray Serve with 1 and 2 replicas, and the proxy's added latency
bench-ray: $(STAMP)
	$(BIN)/python benchmarks/bench_ray_serve.py

clean:
	rm -rf $(VENV) .warp_cache .pytest_cache
