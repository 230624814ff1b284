# Parallel local jobs (joblib/loky processes). torch_threads=auto (the default) gives each
# job cores // n_jobs threads: on a 2-core machine two jobs with one thread each.
defaults:
  - joblib

n_jobs: 2
