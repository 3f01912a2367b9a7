#!/usr/bin/env bash
# Everything the GPU figures need, in one run on a GPU machine without network access (see
# benchmarks/NOTES.md). Expects warp-lang as an xz-compressed tar in two parts
# (/tmp/parts/part.00 and .device/warp/p1/part.01), unpacked into /tmp/site on the first
# run, and the test wheels (pytest, pluggy, iniconfig, packaging, pytest-timeout, trimesh,
# openimageio, xatlas) under .device/whl. Results land in $OUT.
set -uo pipefail
out=${OUT:-/tmp/out}
mkdir -p /tmp/site "$out"
if [ ! -d /tmp/site/warp ]; then
    cat /tmp/parts/part.00 .device/warp/p1/part.01 | xz -d | tar -x -C /tmp/site || exit 1
    python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .device/whl/*.whl || exit 1
fi
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 WARP_CACHE_PATH=/tmp/wcache
nvidia-smi --query-gpu=name,clocks.sm,clocks.max.sm,driver_version --format=csv | tee "$out/gpu.txt"
timeout 200 python3 -m pytest -q -p no:cacheprovider tests/test_gabor_cuda.py tests/test_tangents.py \
    tests/test_coherence.py \
    2>&1 | tail -5 | tee "$out/pytest.txt"
timeout 150 python3 benchmarks/bench_noise.py --device cuda --out "$out/bench_noise.json" 2>&1 \
    | grep -v "CUDA warning" | tee "$out/bench_noise.txt"
timeout 120 python3 benchmarks/bench_render.py --device cuda --repeat 3 --out "$out/bench_render.json" 2>&1 \
    | tail -14 | tee "$out/bench_render.txt"
timeout 120 python3 benchmarks/bench_normal_maps.py --device cuda --json "$out/bench_normal_maps.json" \
    2>&1 | tail -5  # the table printed, its JSON under $out
timeout 90 ncu --section SpeedOfLight --kernel-name regex:gabor_ python3 benchmarks/profile_noise.py 2000000 \
    > "$out/ncu.txt" 2>&1
grep -E "gabor_|Throughput|Duration" "$out/ncu.txt" | head -30
