#!/usr/bin/env bash
# The GPU figures of the performance table (benchmarks/NOTES.md, "GPU end to end") for one
# source tree, so that two trees (before and after a change) run on the same machine in one
# call. Expects warp-lang and the wheels installed under /tmp/site (benchmarks/gpu_run.sh
# unpacks them). Usage: bash benchmarks/gpu_table.sh TREE OUTDIR [LABEL]
# ROWS="coherent points-npy ..." runs only the steps named (default: all of them).
set -uo pipefail
tree=$(cd "$1" && pwd)
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)  # this script's benchmarks (the client)
out=$2
label=${3:-$(basename "$tree")}
mkdir -p "$out"
# WARP_CACHE_PATH may be given: two trees whose kernels are the same then share one cache
export PYTHONPATH=/tmp/site:$tree PYTHONUNBUFFERED=1 WARP_CACHE_PATH=${WARP_CACHE_PATH:-/tmp/wcache-$label}
cd "$tree" || exit 1
log="$out/$label.txt"
step() {  # step SECONDS NAME CMD...: one timed step, its tail into the log
    local limit=$1 name=$2
    shift 2
    if [ -n "${ROWS:-}" ] && [[ " $ROWS " != *" $name "* ]]; then return; fi
    echo "== $label: $name" | tee -a "$log"
    timeout "$limit" "$@" 2>&1 | grep -v "CUDA warning" | tail -n 12 | tee -a "$log"
}
step 120 coherent python3 benchmarks/bench_coherent.py --device cuda:0 --out "$out/$label-coherent.json"
step 150 noise python3 benchmarks/bench_noise.py --device cuda --out "$out/$label-noise.json"
step 150 points python3 benchmarks/bench_service_memory.py --points 4000000 --filtered --device cuda
step 120 render-http-512 python3 benchmarks/bench_http_render.py --size 512 --subdiv 5 --device cuda
step 200 render-http-1024 python3 benchmarks/bench_http_render.py --size 1024 --subdiv 8 --repeat 3 --device cuda
step 150 render-lib-1024 python3 benchmarks/bench_render.py --device cuda --size 1024 --repeat 3
step 150 mesh-decode python3 benchmarks/bench_mesh_decode.py --device cuda --formats ply,glb --repeat 3
# this checkout's client (no quadratic send) against TREE's server: before/after comparable
step 150 points-this-client python3 "$here/bench_service_memory.py" --tree "$tree" --points 4000000 --filtered --device cuda
step 150 points-npy python3 benchmarks/bench_service_memory.py --points 4000000 --filtered --device cuda --body npy
step 200 points-host python3 benchmarks/bench_points_host.py --points 4000000 --filtered --device cuda --server
# determinism on the card: smooth normals, BVH builds, renders at once and as jobs
step 300 determinism python3 -m pytest -q -p no:cacheprovider tests/test_mesh_normals.py "tests/service/test_render_bake.py::test_large_meshes_become_jobs_above_async_faces"
