# NR-DDPG (Tessler et al. 2019, NR-MDP; SPEC §3): the adversary acts in the user's action
# space; the executed action is (1-alpha)·user + alpha·adversary; no external force.
# The family's values and sources are PR-DDPG's (pr_ddpg.yaml); only the name differs.
defaults:
  - pr_ddpg
  - _self_

name: nr_ddpg
