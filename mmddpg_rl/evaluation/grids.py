"""The evaluation grids (SPEC §4), read from each task's definition, and the checks of
their names.

Every grid is a list of plain dicts (one per configuration) whose keys are the columns the
result frames carry, in this order:

- ``magnitude`` force grids (Reacher): ``mean_magnitude`` (N) × ``std`` (N), magnitude
  outer: 5 × 4 = 20.
- ``axis_std`` force grids (Pusher; every other task): ``std_<axis>`` (N, zero mean), one
  per force component (``std_x``, ``std_y``, ``std_z`` for one body).
- ``mismatch``: ``gear_scale`` × ``damping_scale``, damping outer: 5 × 5 = 25.
- ``mass_friction`` (RARL's test conditions): ``mass_scale`` × ``friction_scale``, friction
  outer.
"""

from __future__ import annotations

from ..envs import TaskSpec, task_spec
from ..envs.specs import DAMPING_SCALES, GEAR_SCALES
from ..errors import bad_value

#: Discount of the score ``sum_k gamma^k c_{k+1}`` (SPEC §4).
GAMMA = 0.99

PROTOCOLS = ("disturbance", "mismatch", "mass_friction")
#: The paper's two, which the paper's study runs
PAPER_PROTOCOLS = ("disturbance", "mismatch")
#: The model scales a configuration may set (1.0 where it does not).
MODEL_SCALES = ("gear_scale", "damping_scale", "mass_scale", "friction_scale")

#: Reacher's grid, as conf/env/reacher.yaml defines it (kept for the tests and docs)
REACHER_FORCE_MEANS = (0.0, 1.0, 2.0, 3.0, 5.0)
REACHER_FORCE_STDS = (0.0, 0.5, 1.0, 2.0)
PUSHER_FORCE_STDS = ((0.5, 0.5, 0.2), (1.0, 1.0, 0.5), (2.0, 2.0, 1.0))
MISMATCH_DAMPING_SCALES = DAMPING_SCALES
MISMATCH_GEAR_SCALES = GEAR_SCALES

#: The paper's episode counts per configuration
PAPER_EPISODES = {"disturbance": 500, "mismatch": 100}
#: Every protocol's default (mass × friction: as mismatch)
DEFAULT_EPISODES = {**PAPER_EPISODES, "mass_friction": 100}

#: SPEC §6's reference episodes (SB3 DDPG's numbers): nominal env, no force, episode ``i``
#: reset with Gymnasium seed ``CALIBRATION_RESET_SEED + i``.
CALIBRATION_EPISODES = 50
CALIBRATION_RESET_SEED = 10_000


def as_task(env: str | TaskSpec) -> TaskSpec:
    """A task given by name (a task of ``conf/env``) or as a :class:`TaskSpec`."""
    return env if isinstance(env, TaskSpec) else task_spec(env)


def check_protocol(protocol) -> str:
    if not isinstance(protocol, str) or protocol not in PROTOCOLS:
        raise bad_value("protocol", protocol, f"one of {list(PROTOCOLS)}")
    return protocol


def force_columns(env: str | TaskSpec) -> list[str]:
    """The per-episode force columns: ``force_<axis>`` per force component."""
    return [f"force_{a}" for a in as_task(env).axis_names]


def config_columns(env: str | TaskSpec, protocol: str) -> list[str]:
    """The configuration's own columns of the result frames of ``(env, protocol)``."""
    task = as_task(env)
    if check_protocol(protocol) == "mismatch":
        return ["gear_scale", "damping_scale"]
    if protocol == "mass_friction":
        return ["mass_scale", "friction_scale"]
    if task.disturbance.kind == "magnitude":
        return ["mean_magnitude", "std"]
    return [f"std_{a}" for a in task.axis_names]


def axis_stds(row) -> list[float]:
    """The per-axis force stds of one ``axis_std`` configuration (a result row), in column
    order: the ``std_<axis>`` columns, not a statistic's (``std_cost``). A NaN is another
    task's axis, in a table of several tasks' grids, and is left out."""
    return [row[c] for c in row.index
            if str(c).startswith("std_") and str(c) != "std_cost" and row[c] == row[c]]


def protocol_grid(env: str | TaskSpec, protocol: str) -> list[dict[str, float]]:
    """The configurations of ``protocol`` on ``env``, in evaluation order (SPEC §4).

    >>> len(protocol_grid("reacher", "disturbance")), len(protocol_grid("pusher", "mismatch"))
    (20, 25)
    """
    task = as_task(env)
    if check_protocol(protocol) == "mismatch":
        return [{"gear_scale": g, "damping_scale": d}
                for d in task.damping_scales for g in task.gear_scales]
    if protocol == "mass_friction":
        return [{"mass_scale": m, "friction_scale": f}
                for f in task.friction_scales for m in task.mass_scales]
    grid = task.disturbance
    if grid.kind == "magnitude":
        return [{"mean_magnitude": m, "std": s} for m in grid.means for s in grid.stds]
    unit = task.force_bound if grid.relative else 1.0
    cols = config_columns(task, protocol)
    rows = []
    for row in grid.axis_stds:
        stds = row * len(cols) if len(row) == 1 else row
        rows.append({c: float(v) * unit for c, v in zip(cols, stds)})
    return rows
