# Issue 31's study: MMDDPG where adversarial training is known to help, RARL's own tasks
# (plan, measured costs and pieces: docs/rarl_study.md; the claims, fixed before its numbers:
# mmddpg_rl/claims/rarl_tasks.py). A piece: one (task, algo) 5-seed batch per process, two
# processes per sitting, e.g.
#   python recipes/study.py --config-name study_rarl_tasks envs=[halfcheetah] algos=[ddpg,td3]
# then, per bundled policy, the attack at the attack scan's bounds (docs/rarl_study.md).
defaults:
  - study
  - _self_

name: rarl_tasks
envs: [hopper, halfcheetah]      # Walker2d-v5 too if the budget allows
algos: [ddpg, td3, rarl, mmddpg] # PR-DDPG and NR-DDPG too if the budget allows
seeds: 5
total_steps: 100000              # the paper's budget; docs/rarl_study.md: 55 min (DDPG) to 1.9 h (MMDDPG) a batch
protocols: [disturbance, mismatch, mass_friction]  # RARL's test conditions: mass × friction
eval_episodes: 100                # per configuration on every grid (null: the paper's 500 on the force grid)
jobs: 2
torch_threads: 1
bundle: results/rarl_tasks
