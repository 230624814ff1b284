# Pusher-v5 (the paper's task; SPEC §2): obs 23, user action 7 in [-2, 2], 100 steps.
# This file is the task's whole definition (see conf/env/reacher.yaml).
defaults:
  - /env_schema@_here_
  - _self_

name: pusher
id: Pusher-v5
label: Pusher
max_episode_steps: 100
bodies: [r_wrist_roll_link]  # [paper Table I]
force_axes: [xyz]
force_bound: 0.5             # [paper Table I] N per axis
arm_joints: [r_shoulder_pan_joint, r_shoulder_lift_joint, r_upper_arm_roll_joint,
             r_elbow_flex_joint, r_forearm_roll_joint, r_wrist_flex_joint, r_wrist_roll_joint]
terminates: false
# [paper §V / SPEC §4] zero-mean constant force, per-axis std (x, y, z) in N
disturbance:
  kind: axis_std
  axis_stds: [[0.5, 0.5, 0.2], [1.0, 1.0, 0.5], [2.0, 2.0, 1.0]]
attack_bounds: [0.5, 1.0, 2.0]     # [ours, docs/attack.md]
scan_bounds: [0.1, 0.2, 0.5, 1.0, 2.0]
gear_scale: 1.0
damping_scale: 1.0
body: null
# [ours, docs/attack.md "The worst case"] simple state-feedback attackers (see reacher.yaml)
attack_family:
  - name: wrist_from_object
    kind: away
    terms: [{from: r_wrist_roll_link, to: object}]
    note: push the wrist away from the object
  - name: cost_gradient
    kind: away
    # Pusher-v5's cost 0.5·|tips − object| + |object − goal| (+ control): its gradient in
    # the fingertip's and the object's positions, applied at the wrist
    terms: [{from: tips_arm, to: object, weight: 0.5}, {from: object, to: goal, weight: 1.0}]
    note: push along the gradient of the cost's distance terms
  - name: object_from_goal
    kind: away
    terms: [{from: object, to: goal}]
    note: push the wrist the way that moves the object away from the goal
  - name: against_velocity
    kind: against_velocity
    body: r_wrist_roll_link
    note: push against the wrist's velocity
