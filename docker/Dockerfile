# gabortex, CPU image. Build context: the repository root, with the project and its runtime
# dependencies as wheels in docker/wheels (docker/test-in-containers.sh makes them with
# `pip wheel`), so the build needs no package index:
#
#   docker build -f docker/Dockerfile --build-arg BASE_IMAGE=gabortex-base:bookworm -t gabortex:cpu .
#
# BASE_IMAGE: any Debian/Ubuntu-like image with python3 (>= 3.11) and its venv module whose
# Python matches the wheels' (cp311 here); the official python:3.11-slim-bookworm works
# where a registry is reachable. Targets: `runtime` (the service) and `integration`
# (runtime + pytest/httpx + tests/integration, for the compose test).
ARG BASE_IMAGE=python:3.11-slim-bookworm

FROM ${BASE_IMAGE} AS build
ARG PIP_ARGS="--no-index --find-links /wheels"
COPY docker/wheels /wheels
# the runtime venv, and the test tools for the integration target outside it
RUN python3 -m venv /opt/gabortex \
 && /opt/gabortex/bin/pip install --no-cache-dir $PIP_ARGS gabortex \
 && /opt/gabortex/bin/pip install --no-cache-dir $PIP_ARGS --target /opt/devtools \
        pytest pytest-timeout httpx \
 && /opt/gabortex/bin/pip uninstall -y -q pip setuptools
# no test suites or examples of the dependencies in the image
RUN find /opt/gabortex/lib -depth -type d -name tests -path '*/site-packages/*' -exec rm -rf {} + \
 && rm -rf /opt/gabortex/lib/python3*/site-packages/warp/examples

FROM ${BASE_IMAGE} AS runtime
RUN useradd --system --uid 10001 --user-group --home-dir /opt/gabortex --no-create-home gabortex
COPY --from=build /opt/gabortex /opt/gabortex
COPY docker/warm_cache.py /opt/gabortex/warm_cache.py
ENV PATH=/opt/gabortex/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    WARP_CACHE_PATH=/opt/gabortex/warp-cache \
    GABORTEX_HOST=0.0.0.0 \
    GABORTEX_PORT=8000 \
    GABORTEX_DEVICE=cpu
RUN mkdir -p "$WARP_CACHE_PATH" && chown gabortex:gabortex "$WARP_CACHE_PATH"
USER gabortex
# compile every kernel module into the image's cache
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
