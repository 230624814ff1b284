# Training config: one (env, algo, seed) run. Defaults = paper Table II (SPEC §3).
# `python recipes/train.py env=reacher algo=mmddpg seed=0`
defaults:
  - train_schema
  - env: reacher
  - algo: ddpg
  - _self_

seed: 0
seeds: null              # e.g. seeds='[0,1,2,3,4,5,6,7,8,9]': train them together, one MLflow run each
total_steps: 100000       # paper: 100k env steps
learning_starts: 5000     # uniform random actions for the first steps (SPEC §3)
batch_size: 128           # paper Table II
buffer_size: 1000000      # paper Table II
updates_per_step: 1       # one gradient step per env step (paper)
checkpoint_every: 5000    # env steps; taken at the next episode boundary
resume: null              # a checkpoint directory (or a run's checkpoint root)
checkpoint_dir: null      # null: <project>/checkpoints/<mlflow run id>
keep_checkpoints: 2
keep_artifact_checkpoints: null  # periodic copies kept in MLflow besides final; null: keep_checkpoints, 0: final only
log_every: 1000
torch_threads: auto       # auto: the cores this run may use (a multirun's jobs share them); N: N threads (1: the old default); 0: torch's default
device: cpu               # or cuda / cuda:N: networks, noise, replay and updates on the GPU; MuJoCo stays on the CPU
matmul_precision: highest # medium: bfloat16 matmuls where the CPU/GPU has them (faster, different numbers)
progress: auto            # auto: a bar on a terminal, log lines otherwise
evaluate_at_end: false    # run the robustness suite (SPEC §4) when training ends
eval_episodes: null       # episodes per configuration then; null: the paper's 500 / 100

mlflow:
  tracking_uri: null      # null: $MLFLOW_TRACKING_URI, else sqlite:///<project>/mlflow.db
  experiment: mmddpg_rl
  run_name: null
  tags: {}                # extra run tags, e.g. +mlflow.tags.note=baseline
  parent_run_id: null     # nest under this run in the UI (sweeps and studies set it)

hydra:
  callbacks:
    mlflow_sweep:  # multirun: one MLflow parent run per sweep, jobs nested under it
      _target_: mmddpg_rl.sweeps.SweepCallback
  run:
    # a resumed run keeps its own name (recipes/train.py's run_dir reads its checkpoint)
    dir: outputs/${train_run_dir:${env.name},${algo.name},${seed},${resume}}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${env.name}-${algo.name}-seed${seed}
  job:
    chdir: false
