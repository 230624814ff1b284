# Reacher-v5 (the paper's task; SPEC §2): obs 10, user action 2 in [-1, 1], 50 steps.
# This file is the task's whole definition: training reads it through Hydra, and the
# evaluation, report and bundles read it through mmddpg_rl.envs.TASKS.
defaults:
  - /env_schema@_here_
  - _self_

name: reacher
id: Reacher-v5
label: Reacher
max_episode_steps: 50
# [SPEC §2] the paper's Table I says `tips_arm`, which Reacher-v5 does not have
bodies: [fingertip]
force_axes: [xy]
force_bound: 1.0     # [paper Table I] N per axis, training bound of the adversary
arm_joints: [joint0, joint1]  # damping mismatch: the arm only, never the target slides
terminates: false
# [paper §V / SPEC §4] constant force per episode: w ~ N(m·u, σ²·I₂), u uniform direction
disturbance:
  kind: magnitude
  means: [0.0, 1.0, 2.0, 3.0, 5.0]
  stds: [0.0, 0.5, 1.0, 2.0]
attack_bounds: [1.0, 5.0, 200.0]   # [ours, docs/attack.md] 200 N from the attack scan
scan_bounds: [5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0]
# the run's own mismatch (1.0 = nominal), applied from nominal values
gear_scale: 1.0
damping_scale: 1.0
body: null        # null: the task's bodies above (a one-body override)
# [ours, docs/attack.md "The worst case"] simple state-feedback attackers played beside the
# trained one at every attack bound: each step a direction from the current state, and the
# force bound·sign(direction) on each pushed axis; the attack protocol's worst case is the
# strongest of them and the trained attacker
attack_family:
  - name: away_from_target
    kind: away
    terms: [{from: fingertip, to: target}]  # also the distance cost's gradient at the tip
    note: push the fingertip away from the target
  - name: against_velocity
    kind: against_velocity
    body: fingertip
    note: push against the fingertip's velocity
  - name: along_velocity
    kind: along_velocity
    body: fingertip
    note: push along the fingertip's velocity (overshoot)
