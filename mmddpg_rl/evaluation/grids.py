"""The evaluation grids of SPEC §4, in one table, and the checks of their names.

Every grid is a list of plain dicts (one per configuration) whose keys are the columns the
result frames carry, in this order:

- Reacher disturbance: ``mean_magnitude`` (N) × ``std`` (N), magnitude outer: 5 × 4 = 20.
- Pusher disturbance: ``std_x``, ``std_y``, ``std_z`` (N, zero mean): 3.
- Mismatch (both tasks): ``gear_scale`` × ``damping_scale``, damping outer: 5 × 5 = 25.
"""

from __future__ import annotations

from ..envs import task_spec
from ..errors import bad_value

#: Discount of the score ``sum_k gamma^k c_{k+1}`` (SPEC §4).
GAMMA = 0.99

PROTOCOLS = ("disturbance", "mismatch")

#: Reacher: mean force magnitude m (N) and isotropic std sigma (N); w ~ N(m·u, sigma²·I2).
REACHER_FORCE_MEANS = (0.0, 1.0, 2.0, 3.0, 5.0)
REACHER_FORCE_STDS = (0.0, 0.5, 1.0, 2.0)
#: Pusher: zero-mean force with these per-axis stds (x, y, z) in newtons.
PUSHER_FORCE_STDS = ((0.5, 0.5, 0.2), (1.0, 1.0, 0.5), (2.0, 2.0, 1.0))
#: Model mismatch: scales of the arm joints' damping and of every actuator's gear.
MISMATCH_DAMPING_SCALES = (0.2, 0.5, 1.0, 2.0, 5.0)
MISMATCH_GEAR_SCALES = (0.5, 0.8, 1.0, 1.2, 1.5)

#: The paper's episode counts per configuration.
PAPER_EPISODES = {"disturbance": 500, "mismatch": 100}

#: SPEC §6's reference episodes (SB3 DDPG's numbers): nominal env, no force, episode ``i``
#: reset with Gymnasium seed ``CALIBRATION_RESET_SEED + i``.
CALIBRATION_EPISODES = 50
CALIBRATION_RESET_SEED = 10_000


def check_protocol(protocol) -> str:
    if not isinstance(protocol, str) or protocol not in PROTOCOLS:
        raise bad_value("protocol", protocol, f"one of {list(PROTOCOLS)}")
    return protocol


def config_columns(env: str, protocol: str) -> list[str]:
    """The configuration's own columns of the result frames of ``(env, protocol)``."""
    task = task_spec(env)
    if check_protocol(protocol) == "mismatch":
        return ["gear_scale", "damping_scale"]
    if task.name == "reacher":
        return ["mean_magnitude", "std"]
    return ["std_x", "std_y", "std_z"]


def protocol_grid(env: str, protocol: str) -> list[dict[str, float]]:
    """The configurations of ``protocol`` on ``env``, in evaluation order (SPEC §4).

    >>> len(protocol_grid("reacher", "disturbance")), len(protocol_grid("pusher", "mismatch"))
    (20, 25)
    """
    task = task_spec(env)
    if check_protocol(protocol) == "mismatch":
        return [
            {"gear_scale": g, "damping_scale": d}
            for d in MISMATCH_DAMPING_SCALES
            for g in MISMATCH_GEAR_SCALES
        ]
    if task.name == "reacher":
        return [
            {"mean_magnitude": m, "std": s} for m in REACHER_FORCE_MEANS for s in REACHER_FORCE_STDS
        ]
    if task.name == "pusher":
        return [{"std_x": x, "std_y": y, "std_z": z} for x, y, z in PUSHER_FORCE_STDS]
    raise bad_value("env", env, "a task with a disturbance grid: 'reacher' or 'pusher'")
