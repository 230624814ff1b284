"""Facts about the two MuJoCo tasks (SPEC §2), kept in one table."""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import bad_value


@dataclass(frozen=True)
class TaskSpec:
    name: str
    gym_id: str
    max_episode_steps: int
    body: str  # the body the force adversary pushes
    force_dim: int  # world axes x, y[, z]
    force_bound: float  # training bound on each force axis, newtons
    arm_joints: tuple[str, ...]  # joints whose damping the mismatch protocol scales


TASKS: dict[str, TaskSpec] = {
    "reacher": TaskSpec(
        name="reacher",
        gym_id="Reacher-v5",
        max_episode_steps=50,
        # The paper's Table I says `tips_arm`, which Reacher-v5 does not have (SPEC §2).
        body="fingertip",
        force_dim=2,
        force_bound=1.0,
        arm_joints=("joint0", "joint1"),
    ),
    "pusher": TaskSpec(
        name="pusher",
        gym_id="Pusher-v5",
        max_episode_steps=100,
        body="r_wrist_roll_link",
        force_dim=3,
        force_bound=0.5,
        arm_joints=(
            "r_shoulder_pan_joint",
            "r_shoulder_lift_joint",
            "r_upper_arm_roll_joint",
            "r_elbow_flex_joint",
            "r_forearm_roll_joint",
            "r_wrist_flex_joint",
            "r_wrist_roll_joint",
        ),
    ),
}


def task_spec(name: str) -> TaskSpec:
    try:
        return TASKS[name]
    except KeyError:
        raise bad_value("env", name, f"one of {sorted(TASKS)}") from None
