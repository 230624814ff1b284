# Ray: `hydra/launcher=ray_cluster` (`make setup` installs it: ray with the test extra, the
# plugin --no-deps, since `.[cluster]` would downgrade MLflow's cloudpickle; README).
# Connects to a running cluster (`ray start --head` first) or starts a local one. Point
# mlflow.tracking_uri at a tracking server reachable from every node.
defaults:
  - ray

ray:
  init:
    address: null  # null: start/attach locally; "auto" joins a running cluster
  remote:
    num_cpus: 2
