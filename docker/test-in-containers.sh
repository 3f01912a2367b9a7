#!/usr/bin/env bash
# The containerised test, from nothing but a Docker engine and Debian/PyPI mirrors:
#
#   1. local base images (docker/build-base.sh: debootstrap + docker import; cached)
#   2. wheels of the project and its dependencies for the base image's Python and glibc
#      (pip wheel/download on the host into docker/wheels: the image build is offline)
#   3. docker build of gabortex:cpu (runtime) and gabortex:integration
#   4. cold start of one container to /readyz
#   5. compose: `gabortex` + the integration suite (up --exit-code-from integration)
#   6. compose profile `lb`: two replicas behind nginx, the suite and a request loop
#      through nginx while replica a is stopped and started again
#
# Prints image sizes, build time, cold start, and each step's result; exit status 0 only if
# every step passed. Containers, networks and the compose projects are removed on exit.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-$( [[ -x .venv/bin/python ]] && echo .venv/bin/python || echo python3 )}
BASE_IMAGE=${BASE_IMAGE:-gabortex-base:bookworm}
IMAGE=${GABORTEX_IMAGE:-gabortex:cpu}
TEST_IMAGE=${GABORTEX_TEST_IMAGE:-gabortex:integration}
PROJECT=${COMPOSE_PROJECT:-gabortex-it}
export GABORTEX_IMAGE=$IMAGE GABORTEX_TEST_IMAGE=$TEST_IMAGE

if docker compose version >/dev/null 2>&1; then COMPOSE=(docker compose)
elif command -v docker-compose >/dev/null; then COMPOSE=(docker-compose)
else echo "test-in-containers: neither 'docker compose' nor docker-compose found" >&2; exit 2; fi
compose() { "${COMPOSE[@]}" -p "$PROJECT" -f docker/compose.yaml "$@"; }
log() { echo "test-in-containers: $*"; }
now() { date +%s.%N; }
secs() { "$PY" -c "import sys; print(f'{float(sys.argv[2]) - float(sys.argv[1]):.1f}')" "$1" "$2"; }

PROBE=""
cleanup() {
    [[ -n "$PROBE" ]] && docker rm -f "$PROBE" >/dev/null 2>&1 || true
    compose --profile lb down -v --remove-orphans >/dev/null 2>&1 || true
}
trap cleanup EXIT
cleanup

# 1. base images
[[ "$BASE_IMAGE" == gabortex-base:* ]] && bash docker/build-base.sh

# 2. wheels, for the base image's Python and glibc
read -r PYV GLIBC < <(docker run --rm "$BASE_IMAGE" python3 -c \
    "import platform, sys; print(f'{sys.version_info[0]}.{sys.version_info[1]}', platform.libc_ver()[1])")
log "base $BASE_IMAGE: python $PYV, glibc $GLIBC"
mkdir -p docker/wheels/project
rm -f docker/wheels/project/*.whl
t0=$(now)
"$PY" -m pip wheel -q --no-deps --wheel-dir docker/wheels/project . > /tmp/gabortex-wheel.log 2>&1 \
    || { cat /tmp/gabortex-wheel.log; exit 1; }
# the project's runtime requirements, from its wheel's metadata (extras left out)
"$PY" - docker/wheels/project/gabortex-*.whl > docker/wheels/requirements.txt <<'PYEOF'
import sys, zipfile
with zipfile.ZipFile(sys.argv[1]) as z:
    meta = next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))
    for line in z.read(meta).decode().splitlines():
        if line.startswith("Requires-Dist:") and "extra ==" not in line:
            print(line.split(":", 1)[1].strip())
PYEOF
# every manylinux tag the base's glibc accepts (pip does not widen a given --platform)
PLATFORMS=()
for ((minor = 17; minor <= ${GLIBC#*.}; minor++)); do
    PLATFORMS+=(--platform "manylinux_2_${minor}_$(uname -m)")
done
PLATFORMS+=(--platform "manylinux2014_$(uname -m)")
download() {
    "$PY" -m pip download -q --find-links docker/wheels --only-binary=:all: \
        --python-version "$PYV" --implementation cp "${PLATFORMS[@]}" "$@"
}
# async-timeout: redis-py's requirement below Python 3.11.3 (bookworm has 3.11.2), which a
# download for "3.11" does not select
download --dest docker/wheels -r docker/wheels/requirements.txt pytest pytest-timeout httpx \
    async-timeout
download --dest docker/wheels/project --no-deps pip
rm -f docker/wheels/gabortex-*.whl  # from earlier layouts: the project wheel lives in project/
log "wheels: $(ls docker/wheels/*.whl docker/wheels/project/*.whl | wc -l) in docker/wheels ($(du -sh docker/wheels | cut -f1)) in $(secs "$t0" "$(now)") s"

# 3. images
t0=$(now)
for target in runtime:"$IMAGE" integration:"$TEST_IMAGE"; do
    docker build -f docker/Dockerfile --build-arg BASE_IMAGE="$BASE_IMAGE" \
        --target "${target%%:*}" -t "${target#*:}" . > /tmp/gabortex-build.log 2>&1 \
        || { tail -40 /tmp/gabortex-build.log; exit 1; }
done
BUILD_S=$(secs "$t0" "$(now)")
size() { docker image inspect -f '{{.Size}}' "$1" | numfmt --to=si --suffix=B; }
log "built $IMAGE ($(size "$IMAGE")) and $TEST_IMAGE ($(size "$TEST_IMAGE")) in $BUILD_S s"

# 4. cold start: docker run -> /readyz 200
t0=$(now)
PROBE=$(docker run -d "$IMAGE")
IP=$(docker inspect -f '{{range .NetworkSettings.Networks}}{{.IPAddress}}{{end}}' "$PROBE")
"$PY" - "$IP" <<'PYEOF'
import sys, time, urllib.request
deadline = time.monotonic() + 300
while True:
    try:
        urllib.request.urlopen(f"http://{sys.argv[1]}:8000/readyz", timeout=2)
        break
    except Exception:
        if time.monotonic() > deadline:
            sys.exit("cold start: not ready after 300 s")
        time.sleep(0.1)
PYEOF
COLD_S=$(secs "$t0" "$(now)")
# a first request, then: did anything compile? (new files in the image's kernel cache)
"$PY" -c "import sys, urllib.request as u; u.urlopen(u.Request(sys.argv[1], b'{\"points\": [[0.1, 0.2, 0.3]]}', {'content-type': 'application/json'}), timeout=60)" "http://$IP:8000/v1/noise/points"
COMPILED=$(docker diff "$PROBE" | grep -c "warp-cache/.*\.o$" || true)
docker rm -f "$PROBE" >/dev/null; PROBE=""
log "cold start (docker run -> /readyz 200): $COLD_S s; kernel objects compiled by the container: $COMPILED"
[[ $COMPILED -eq 0 ]] || { log "FAIL: the image's kernel cache missed modules the service loads"; exit 1; }

# 5. gabortex + integration suite
t0=$(now)
set +e
compose up --abort-on-container-exit --exit-code-from integration gabortex integration \
    > /tmp/gabortex-compose.log 2>&1
SUITE_RC=$?
set -e
SUITE_LINE=$(sed 's/\x1b\[[0-9;]*m//g' /tmp/gabortex-compose.log | grep -E "^integration.*(passed|failed|error)" | tail -1 | sed 's/.*| //')
log "compose suite: exit $SUITE_RC in $(secs "$t0" "$(now)") s: $SUITE_LINE"
[[ $SUITE_RC -eq 0 ]] || tail -60 /tmp/gabortex-compose.log
compose down -v --remove-orphans >/dev/null 2>&1

# 5b. the suite's restart test from the host: the container restarted by `docker restart`
RESTART_RC=skipped
if "$PY" -c "import httpx, pytest" 2>/dev/null; then
    compose up -d gabortex > /tmp/gabortex-restart.log 2>&1
    C=$(compose ps -q gabortex)
    IP=$(docker inspect -f '{{range .NetworkSettings.Networks}}{{.IPAddress}}{{end}}' "$C")
    set +e
    GABORTEX_URL="http://$IP:8000" GABORTEX_RESTART_CMD="docker restart $C" \
        "$PY" -m pytest -q -p no:cacheprovider tests/integration/test_it_determinism.py \
        >> /tmp/gabortex-restart.log 2>&1
    RESTART_RC=$?
    set -e
    log "restart test (docker restart of the container): exit $RESTART_RC: $(tail -1 /tmp/gabortex-restart.log)"
    [[ $RESTART_RC -eq 0 ]] || tail -40 /tmp/gabortex-restart.log
    compose down -v --remove-orphans >/dev/null 2>&1
else
    log "restart test from the host skipped: $PY has no httpx/pytest (make venv)"
fi

# 6. profile lb: suite + request loop through nginx; replica a stopped and started mid-run
t0=$(now)
compose --profile lb up -d lb > /tmp/gabortex-lb-up.log 2>&1 || { cat /tmp/gabortex-lb-up.log; exit 1; }
A=$(compose --profile lb ps -q gabortex-a)
set +e
compose --profile lb run --rm integration-lb > /tmp/gabortex-lb.log 2>&1 &
RUN_PID=$!
set -e
for _ in $(seq 600); do grep -q "lb_check: loop running" /tmp/gabortex-lb.log && break; sleep 0.2; done
sleep 2
log "lb: stopping replica a"; docker stop "$A" >/dev/null
sleep 3
log "lb: starting replica a"; docker start "$A" >/dev/null
set +e
wait "$RUN_PID"
LB_RC=$?
set -e
grep "lb_check:" /tmp/gabortex-lb.log | sed 's/^/  /'
LB_LINE=$(grep -E "lb_check: (PASS|FAIL)" /tmp/gabortex-lb.log | tail -1)
log "lb profile: exit $LB_RC in $(secs "$t0" "$(now)") s"
[[ $LB_RC -eq 0 ]] || tail -80 /tmp/gabortex-lb.log

echo
echo "== containers: summary =="
echo "images: $BASE_IMAGE $(size "$BASE_IMAGE"), $IMAGE $(size "$IMAGE"), $TEST_IMAGE $(size "$TEST_IMAGE")"
echo "build (runtime + integration targets): $BUILD_S s; cold start to ready: $COLD_S s (kernels compiled at start: $COMPILED)"
echo "compose suite: exit $SUITE_RC: $SUITE_LINE"
echo "restart test (docker restart): $RESTART_RC"
echo "lb profile: exit $LB_RC: ${LB_LINE#lb_check: }"
[[ $SUITE_RC -eq 0 && $LB_RC -eq 0 && $RESTART_RC != [1-9]* ]]
