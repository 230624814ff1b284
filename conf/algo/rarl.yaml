# RARL, DDPG form (paper Algorithm 2; SPEC §3): two independent critics on the same cost,
# Q1(s,a) for the user (minimised) and Q2(s,w) for the force adversary (maximised).
# Sources: [T2] paper Table II; [S] SPEC §3; [ours] our choice.
defaults:
  - /rarl_schema@_here_
  - _self_

name: rarl
# 0: both players update every gradient step (paper Algorithm 2) [S]. N > 0: critics every
# step, the user for N steps then the adversary for N steps, like the original RARL's
# alternating iterations [ours].
alternate_every: 0
gamma: 0.99            # [T2]
tau: 0.005             # [T2] all four targets, every gradient step
critic_lr: 1.0e-3      # [T2] both critics
user_lr: 1.0e-4        # [T2]
adversary_lr: 1.0e-4   # [T2]
actor_hidden: [256, 256]   # [T2]
critic_hidden: [256, 256]  # [T2]
actor_activation: tanh     # [T2]
critic_activation: relu    # [ours]
exploration:
  sigma: 0.2           # [T2] per player (user and adversary), in units of its bound
  theta: 0.15          # [S]
  dt: 0.01             # [S]
