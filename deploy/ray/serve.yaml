# Ray Serve config of the gabortex application: `gabortex-serve` (or, with the proxy's
# middleware named by hand, `serve run deploy/ray/serve.yaml`). The same file serves a
# one-machine local cluster and a multi-node cluster (README: "Scale-out on Ray Serve").
# Replica resources are chosen by service.serve_app:build: one GPU per replica where the
# cluster has GPUs, one CPU otherwise. GABORTEX_* settings come from the environment
# (GABORTEX_JOB_STORE=redis://...: jobs that every replica answers for), or from
# runtime_env.env_vars below for a cluster whose nodes do not share the shell's.
# More than one replica needs the Redis job store: with GABORTEX_JOB_STORE=memory each job
# lives in one replica, and gabortex-serve refuses this file (max_replicas: 2) saying so;
# lower max_replicas to 1 to run without Redis.
proxy_location: EveryNode
http_options:
  host: 127.0.0.1
  port: 8000
applications:
  - name: gabortex
    route_prefix: /
    import_path: service.serve_app:build
    deployments:
      - name: gabortex
        max_ongoing_requests: 16
        autoscaling_config:
          min_replicas: 1
          max_replicas: 2
          target_ongoing_requests: 2
          upscale_delay_s: 10
          downscale_delay_s: 120
