# MMDDPG's normaliser ablation (issue: choose eps by measurement; docs/design.md).
# `python recipes/ablation.py`: each variant is the study <name>-<variant> (seeds trained
# together, both protocols), two (variant, env) pieces at a time; each finished piece is
# exported to results/ablations/<name>/ at once. Rerun to continue where it stopped.
defaults:
  - ablation_schema
  - _self_

name: mmddpg_eps
algorithm: mmddpg       # the algorithm whose variants these are
envs: [reacher, pusher]
seeds: 5                 # seeds 0..4, trained together
total_steps: 30000
learning_starts: 5000    # the paper's random steps
eval_episodes: 100       # per configuration, both protocols
jobs: 2
torch_threads: auto      # per run; auto: cores // jobs (at least 1), or an integer >= 1
variants:                # name -> recipes/train.py overrides
  eps1e-6: [algo.eps=1e-6, algo.floor=0.0]   # the literal reading (SPEC's first choice)
  eps1: [algo.eps=1.0, algo.floor=0.0]
  eps1e-3: [algo.eps=1e-3, algo.floor=0.0]
  eps1e-1: [algo.eps=0.1, algo.floor=0.0]
  floor0.1: [algo.eps=1e-6, algo.floor=0.1]  # eps kept small, D >= 0.1 x the batch's return scale
export: true             # rewrite results/ablations/<name>/ after each finished piece
export_only: false       # true: only that, from the store
trained_commit: null     # the commit that trained the runs (null: this checkout's HEAD)
output_dir: null         # null: results/ablations/<name>
dry_run: false
mlflow:
  tracking_uri: null
  experiment: mmddpg_rl

hydra:
  run:
    dir: outputs/ablation/${name}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
