# Pusher-v5: obs 23, user action 7 in [-2, 2], 100 steps; the force adversary pushes
# `r_wrist_roll_link` along x, y, z within ±0.5 N during training (SPEC §2).
defaults:
  - /env_schema@_here_
  - _self_

name: pusher
gear_scale: 1.0
damping_scale: 1.0
body: null        # null: the task's disturbed body (SPEC §2)
arm_joints: null  # null: the task's arm joints (damping mismatch)
