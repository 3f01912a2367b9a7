# The containerised test (run from the repository root; images from
# docker/test-in-containers.sh, or: docker build -f docker/Dockerfile --target runtime|integration):
#
#   docker-compose -f docker/compose.yaml up --abort-on-container-exit --exit-code-from integration
#
# starts `gabortex`, waits for its healthcheck (/readyz), runs the integration suite against
# http://gabortex:8000 and exits with the suite's status. Profile `lb`: two replicas behind
# nginx, their jobs in one Redis (any replica answers for any job: no affinity), and the
# suite plus a request loop against the balancer, while the driver script stops and starts
# one replica (see test-in-containers.sh):
#
#   docker-compose -f docker/compose.yaml --profile lb up -d lb
#   docker-compose -f docker/compose.yaml --profile lb run --rm integration-lb
#
# Works with the docker-compose v1 tool (1.28+: profiles, depends_on conditions) and with
# `docker compose`.

x-gabortex: &gabortex
  image: ${GABORTEX_IMAGE:-gabortex:cpu}
  environment: &gabortex-env
    GABORTEX_DEVICE: cpu
    GABORTEX_WORKERS: "1"
    # the integration suite's small limits (tests/integration/conftest.py LOCAL_LIMITS)
    GABORTEX_MAX_BODY_BYTES: "4194304"
    GABORTEX_MAX_JSON_BYTES: "1048576"
    GABORTEX_MAX_POINTS: "50000"
    GABORTEX_MAX_VERTICES: "20000"
    GABORTEX_MAX_FACES: "40000"
    GABORTEX_MAX_IMAGE_PIXELS: "262144"
    GABORTEX_MAX_SPECTRUM_SIZE: "129"
  healthcheck:
    test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=3)"]
    interval: 2s
    timeout: 4s
    retries: 5
    start_period: 120s
  stop_grace_period: 20s

services:
  gabortex:
    <<: *gabortex

  integration:
    image: ${GABORTEX_TEST_IMAGE:-gabortex:integration}
    depends_on:
      gabortex:
        condition: service_healthy
    environment:
      GABORTEX_URL: http://gabortex:8000

  # -- profile lb: two replicas behind nginx ----------------------------------------------
  # fixed addresses: nginx resolves its upstreams once, and a restarted replica must come
  # back where nginx looks for it. The subnet (GABORTEX_LB_PREFIX.0/24) lies outside
  # Docker's default pools (172.17-31.x, 192.168.x), which compose's default networks use.
  redis:
    image: ${GABORTEX_REDIS_IMAGE:-gabortex-redis:bookworm}
    profiles: ["lb"]
    command: ["redis-server", "--bind", "0.0.0.0", "--protected-mode", "no", "--save", "",
              "--appendonly", "no"]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 2s
      timeout: 3s
      retries: 10
    networks:
      lbnet:
        ipv4_address: ${GABORTEX_LB_PREFIX:-10.213.47}.13

  gabortex-a:
    <<: *gabortex
    profiles: ["lb"]
    environment: &gabortex-lb-env
      <<: *gabortex-env
      GABORTEX_JOB_STORE: redis://${GABORTEX_LB_PREFIX:-10.213.47}.13:6379/0
      GABORTEX_JOB_LEASE_S: "5"
    depends_on:
      redis:
        condition: service_healthy
    networks:
      lbnet:
        ipv4_address: ${GABORTEX_LB_PREFIX:-10.213.47}.11

  gabortex-b:
    <<: *gabortex
    profiles: ["lb"]
    environment: *gabortex-lb-env
    depends_on:
      redis:
        condition: service_healthy
    networks:
      lbnet:
        ipv4_address: ${GABORTEX_LB_PREFIX:-10.213.47}.12

  lb:
    image: ${GABORTEX_NGINX_IMAGE:-gabortex-nginx:bookworm}
    profiles: ["lb"]
    command: ["nginx", "-c", "/etc/gabortex/nginx.conf", "-g", "daemon off;"]
    volumes:
      - ./nginx.conf:/etc/gabortex/nginx.conf:ro
    depends_on:
      gabortex-a:
        condition: service_healthy
      gabortex-b:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/8000"]
      interval: 2s
      timeout: 3s
      retries: 10
    networks:
      lbnet:
        ipv4_address: ${GABORTEX_LB_PREFIX:-10.213.47}.10

  integration-lb:
    image: ${GABORTEX_TEST_IMAGE:-gabortex:integration}
    profiles: ["lb"]
    depends_on:
      lb:
        condition: service_healthy
    environment:
      GABORTEX_URL: http://lb:8000
      GABORTEX_BEHIND_LB: "1"
      GABORTEX_SHARED_JOBS: "1"
      GABORTEX_REPLICAS: http://gabortex-a:8000 http://gabortex-b:8000
    command: ["python", "tests/integration/lb_check.py"]
    networks:
      lbnet: {}

networks:
  lbnet:
    ipam:
      config:
        - subnet: ${GABORTEX_LB_PREFIX:-10.213.47}.0/24
