# DDPG on cost, no adversary (the env applies no force).
# Sources: [T2] paper Table II; [S] SPEC §3 (usual OU defaults); [ours] our choice.
defaults:
  - /ddpg_schema@_here_
  - _self_

name: ddpg
gamma: 0.99            # [T2]
tau: 0.005             # [T2] soft update of every target after every gradient step
critic_lr: 1.0e-3      # [T2]
user_lr: 1.0e-4        # [T2]
adversary_lr: 1.0e-4   # [T2] (unused here)
actor_hidden: [256, 256]   # [T2]
critic_hidden: [256, 256]  # [T2]
actor_activation: tanh     # [T2] tanh in actor hidden layers
critic_activation: relu    # [ours] the paper does not say; ReLU is the DDPG norm
exploration:
  sigma: 0.2           # [T2] in units of the player's bound
  theta: 0.15          # [S] not in the paper
  dt: 0.01             # [S] not in the paper
