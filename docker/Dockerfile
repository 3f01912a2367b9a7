# gabortex, CPU image. Build context: the repository root, with wheels made on the host by
# docker/test-in-containers.sh (pip wheel/download), so that the build needs no index:
#   docker/wheels/*.whl + requirements.txt  the dependencies (runtime and test tools)
#   docker/wheels/project/*.whl             the gabortex wheel and a pip wheel
#
#   docker build -f docker/Dockerfile --build-arg BASE_IMAGE=gabortex-base:bookworm \
#       --target runtime -t gabortex:cpu .
#
# BASE_IMAGE: a Debian-like image with python3 (>= 3.11) and its venv module, the Python
# the wheels were made for (cp311 here); python:3.11-slim-bookworm where a registry is
# reachable. Layers: dependencies (cached until they change), then the project and the
# Warp kernel cache compiled for it. Targets: `runtime` (the service) and `integration`
# (runtime + pytest/httpx + tests/integration, for the compose test).
ARG BASE_IMAGE=python:3.11-slim-bookworm

FROM ${BASE_IMAGE} AS build
ARG PIP_ARGS="--no-index --find-links /wheels"
COPY docker/wheels/*.whl docker/wheels/requirements.txt /wheels/
# the dependencies' venv (no pip left in it), and the test tools outside it
RUN python3 -m venv /opt/gabortex \
 && /opt/gabortex/bin/pip install --no-cache-dir $PIP_ARGS -r /wheels/requirements.txt \
 && /opt/gabortex/bin/pip install --no-cache-dir $PIP_ARGS --target /opt/devtools \
        pytest pytest-timeout httpx \
 && /opt/gabortex/bin/pip uninstall -y -q pip setuptools \
 && find /opt/gabortex/lib -depth -type d -name tests -path '*/site-packages/*' -exec rm -rf {} + \
 && rm -rf /opt/gabortex/lib/python3*/site-packages/warp/examples

FROM ${BASE_IMAGE} AS runtime
RUN useradd --system --uid 10001 --user-group --home-dir /opt/gabortex --no-create-home gabortex
COPY --from=build /opt/gabortex /opt/gabortex
ENV PATH=/opt/gabortex/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    WARP_CACHE_PATH=/opt/gabortex/warp-cache \
    GABORTEX_HOST=0.0.0.0 \
    GABORTEX_PORT=8000 \
    GABORTEX_DEVICE=cpu
# the project, installed by a pip run from its wheel (so the venv keeps no pip)
COPY docker/wheels/project /tmp/project
COPY docker/warm_cache.py /opt/gabortex/warm_cache.py
RUN set -- /tmp/project/pip-*.whl \
 && python "$1/pip" install -q --no-cache-dir --no-index --no-deps /tmp/project/gabortex-*.whl \
 && rm -rf /tmp/project \
 && mkdir -p "$WARP_CACHE_PATH" && chown gabortex:gabortex "$WARP_CACHE_PATH"
USER gabortex
# compile every kernel module into the image's cache: no compiling at start-up
RUN python /opt/gabortex/warm_cache.py --cpu
EXPOSE 8000
HEALTHCHECK --interval=5s --timeout=4s --start-period=120s --retries=3 \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/readyz' % os.environ.get('GABORTEX_PORT', '8000'), timeout=3)"]
CMD ["gabortex-server"]

FROM runtime AS integration
COPY --from=build /opt/devtools /opt/devtools
COPY tests/integration /app/tests/integration
ENV PYTHONPATH=/opt/devtools
WORKDIR /app
CMD ["python", "-m", "pytest", "-ra", "-p", "no:cacheprovider", "tests/integration"]
