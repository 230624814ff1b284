# Reacher-v5: obs 10, user action 2 in [-1, 1], 50 steps; the force adversary pushes
# `fingertip` along x, y within ±1 N during training (SPEC §2; the paper's `tips_arm` is a
# Pusher body). Scales model a mismatched actuator (1.0 = nominal).
defaults:
  - /env_schema@_here_
  - _self_

name: reacher
gear_scale: 1.0
damping_scale: 1.0
body: null        # null: the task's disturbed body (SPEC §2)
arm_joints: null  # null: the task's arm joints (damping mismatch)
