# The paper's whole study: 2 envs × 5 algos × 10 seeds, each trained (100k steps) then
# evaluated on both protocols. Restartable: finished work in the MLflow store, or in the
# results bundle (bundle=results/<name>), is skipped; each finished batch is exported to it.
# Quick look: `python recipes/study.py name=quick seeds=2 total_steps=20000 eval_episodes=50`
defaults:
  - study_schema
  - _self_

name: paper
envs: [reacher, pusher]
# algos: the paper's five from the registry (ddpg, mmddpg, rarl, pr_ddpg, nr_ddpg); TD3 is an
# optional baseline: algos=[ddpg,mmddpg,rarl,pr_ddpg,nr_ddpg,td3]
seeds: 10
seeds_together: true    # an (env, algo)'s seeds to train go to one process, trained as one batch
batch_seeds: null       # or B: seeds together in fixed blocks of B (0..B-1, B..2B-1, ...)
only_seeds: null        # or a list: this invocation trains/evaluates only these seeds (a piece)
total_steps: 100000
eval_episodes: null     # null: the paper's 500 (disturbance) / 100 (mismatch) per config
protocols: [disturbance, mismatch]   # the paper's two; add mass_friction (RARL's test conditions) and/or attack (the trained attacker)
attack:                 # with protocols=[...,attack]: recipes/evaluate.py's attack node
  bounds: null          # newtons per force axis; null: the task's defaults (docs/attack.md)
  steps: 20000          # attacker training steps per bound and attacker seed
  learning_starts: 5000 # of which uniform random forces, no updates
  batch_size: 128
  hidden: [128, 128]     # the attacker's networks (docs/attack.md, "Width")
  attacker_seeds: [0, 1]
  episodes: 100         # evaluation episodes per condition (nominal, random, attacker)
jobs: 1                 # parallel runs (processes); 2 on a 2-core machine
torch_threads: auto     # per run; auto: cores // jobs (at least 1), or an integer >= 1
train_overrides: []     # extra recipes/train.py arguments, e.g. ["learning_starts=1000"]
dry_run: false
bundle: auto            # results bundle: a path; auto: results/<name> if it exists; null: none
mlflow:
  tracking_uri: null
  experiment: mmddpg_rl

hydra:
  run:
    dir: outputs/study/${name}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
