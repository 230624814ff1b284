# Robustness evaluation of one trained run (SPEC §4).
# `python recipes/evaluate.py run_id=<mlflow run id>` or `checkpoint=<path>`, or a published
# policy: `python recipes/evaluate.py bundle=results/paper run=reacher/mmddpg/seed0`.
defaults:
  - evaluate_schema
  - _self_

run_id: null          # an MLflow run trained by recipes/train.py
checkpoint: null      # or a checkpoint directory
bundle: null          # or a published policy: bundle=results/paper run=reacher/mmddpg/seed0
run: null             #   (the bundle's runs/<env>/<algo>/seed<k>); results: local files only
protocols: [disturbance, mismatch]   # and/or attack: a trained attacker (docs/attack.md)
episodes: null        # per configuration; null = the paper's 500 / 100
seed: 0               # evaluation seed (forces, resets); same seed → same numbers
num_envs: null        # episodes in lockstep; null = library default
progress: true
output_dir: null      # null: Hydra's job directory
torch_threads: auto   # the attack's updates: auto = the cores this process may use (a study: its share); N
attack:               # protocols=[attack]: a DDPG force attacker trained against the policy
  bounds: null        # newtons per force axis; null: the task's defaults (training bound, grid's largest)
  steps: 20000        # attacker training steps per bound and attacker seed
  learning_starts: 5000   # of which uniform random forces, no updates
  batch_size: 128
  hidden: [128, 128]    # the attacker's actor and critic hidden sizes (docs/attack.md, "Width")
  attacker_seeds: [0, 1]
  episodes: 100       # evaluation episodes per condition (nominal, random, attacker)
mlflow:
  tracking_uri: null  # null: $MLFLOW_TRACKING_URI, else the project's SQLite store

hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
