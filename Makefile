# Two entry points for a fresh machine: `make serve` and `make test`.
# Both bootstrap .venv from nothing (python3 -m venv + pip install -e .[dev]) first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export WARP_CACHE_PATH := $(CURDIR)/.warp_cache
HOST ?= 127.0.0.1
PORT ?= 8000

.PHONY: venv serve serve-ray test test-blender blender-extension mutants lint bench bench-service bench-ray clean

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

# the Blender checks (tests/service/test_blender_*.py, skipped by `make test` without bpy):
# bpy 4.5 wants Python 3.11 and numpy < 2, so it gets its own venv, which sees the project's
# .venv through a .pth file (its own numpy 1.26 first)
BPY_VENV := .venv-bpy
test-blender: blender-extension
	$(PYTHON) -m venv $(BPY_VENV)
	$(BPY_VENV)/bin/python -m pip install -q bpy==4.5.17
	$(BIN)/python -c "import sysconfig; print(sysconfig.get_paths()['purelib'])" \
	  > "$$($(BPY_VENV)/bin/python -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")/zz_project.pth"
	PYTHONPATH=$(CURDIR):$(CURDIR)/clients/python/src $(BPY_VENV)/bin/python -m pytest -q \
	  tests/service/test_blender_normal_map.py tests/service/test_blender_roundtrip.py \
	  tests/blender

# the Blender extension (clients/blender) as an installable zip, dist/gabortex-<version>.zip,
# with gabortex-client built from clients/python and httpx's wheels from PyPI
blender-extension: $(STAMP)
	$(BIN)/python clients/blender/build.py --out dist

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
	rm -rf $(VENV) $(BPY_VENV) .warp_cache .pytest_cache
