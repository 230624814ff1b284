# DDPG on cost, no adversary (the env applies no force). No settings of its own: the shared
# ones (paper Table II) and their sources are declared once, in mmddpg_rl/config.py
# (AlgoConfig).
defaults:
  - /ddpg_schema@_here_
  - _self_

name: ddpg
