# RARL, DDPG form (paper Algorithm 2; SPEC §3): two independent critics on the same cost,
# Q1(s,a) for the user (minimised) and Q2(s,w) for the force adversary (maximised).
# Shared settings (paper Table II) and their sources: mmddpg_rl/config.py (AlgoConfig).
# Sources: [S] SPEC §3; [ours] our choice.
defaults:
  - /rarl_schema@_here_
  - _self_

name: rarl
# 0: both players update every gradient step (paper Algorithm 2) [S]. N > 0: critics every
# step, the user for N steps then the adversary for N steps, like the original RARL's
# alternating iterations [ours].
alternate_every: 0
