# Parallel local jobs (joblib/loky processes). On a 2-core machine two jobs with one torch
# thread each use the machine fully: `hydra/launcher=local_parallel torch_threads=1`.
defaults:
  - joblib

n_jobs: 2
