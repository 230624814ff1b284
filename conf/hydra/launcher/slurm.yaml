# Slurm through submitit: `hydra/launcher=slurm hydra.launcher.partition=<yours>`.
# One (env, algo, seed) per task; a 100k-step run needs about 2 cores for 10–20 minutes.
# `make setup` installs the plugin (the test extra). Needs a shared filesystem for the
# sweep directory and the tracking store (or set mlflow.tracking_uri to a tracking server).
defaults:
  - submitit_slurm

timeout_min: 120
cpus_per_task: 2
mem_gb: 8
nodes: 1
tasks_per_node: 1
partition: null
array_parallelism: 64
