# The measured attack bound (docs/attack.md): `python recipes/attack_scan.py task=pusher`
# attacks one published policy at increasing bounds (attack.bounds; null: the task's scan
# list in mmddpg_rl/evaluation/attack_scan.py) until the attacker raises its discounted
# cost by `threshold`, and writes <output>/<env>.{csv,md,png,svg}.
defaults:
  - attack_scan_schema
  - _self_

bundle: results/paper
task: reacher   # the env (named task: `env` is the training config group)
algorithm: ddpg   # the policy's (named algorithm: `algo` is the training config group)
seed: 0
threshold: 0.2         # +20 %, the issue's "can actually hurt"
stop_at_first: true    # the bounds above the first that hurts are not run
judge: attacker        # the rise judged: attacker (the trained attacker) or worst (its seeds and the task's family)
output: results/attack_scan
torch_threads: auto    # the attacker's updates: auto = the cores this process may use; N (1 beside other work)
attack:                # the attack protocol's defaults (conf/evaluate.yaml)
  bounds: null
  steps: 20000
  learning_starts: 5000
  batch_size: 128
  hidden: [128, 128]
  attacker_seeds: [0, 1]
  episodes: 100

hydra:
  run:
    dir: outputs/attack_scan/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
