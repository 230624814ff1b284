"""Disturbed MuJoCo envs: the force adversary, model mismatch, cost keys (SPEC §1–2)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

from torchrl.envs import Compose, EnvBase, InitTracker, TransformedEnv

from ..errors import bad_value
from .disturbance import ForceDisturbance, check_task, make_gym_env
from .specs import TASKS, ForceSite, TaskSpec, task_from_config, task_spec
from .torchrl_env import ADVERSARY_ACTION, USER_ACTION, MujocoBatchEnv
from .transform import TwoPlayerForce, find_two_player, make_transform_env
from omegaconf import OmegaConf
from ..errors import ConfigError

__all__ = [
    "ADVERSARY_ACTION",
    "USER_ACTION",
    "TASKS",
    "ForceDisturbance",
    "ForceSite",
    "MujocoBatchEnv",
    "TaskSpec",
    "TwoPlayerForce",
    "check_env_config",
    "check_task",
    "find_two_player",
    "make_transform_env",
    "task_from_config",
    "make_env",
    "make_gym_env",
    "task_spec",
]


def check_env_config(env_cfg) -> TaskSpec:
    """The task of a run's ``env`` config, every name in it checked against the MuJoCo
    model; a bad value raises one ``ConfigError`` line before any work starts."""


    if OmegaConf.is_config(env_cfg):
        for key in ("name", "id", "bodies", "force_bound"):
            if key in env_cfg and OmegaConf.is_missing(env_cfg, key):
                raise ConfigError(f"env.{key} is required for env={env_cfg.get('name', '?')}"
                                  f" (e.g. env.id=Ant-v5 env.bodies=[torso] env.force_bound=5)")
        env_cfg = OmegaConf.to_container(env_cfg, resolve=True)
    task = task_from_config(env_cfg)
    check_task(task)
    return task


def make_env(
    name: str | TaskSpec,
    *,
    seed: int | Sequence[int] | None = None,
    gear_scale: float = 1.0,
    damping_scale: float = 1.0,
    mass_scale: float = 1.0,
    friction_scale: float = 1.0,
    num_envs: int = 1,
    adversary_force: bool = True,
    init_tracker: bool = True,
    body: str | None = None,
    arm_joints: Sequence[str] | None = None,
    device: str = "cpu",
) -> EnvBase:
    """The TorchRL env of task ``name`` (a name of :data:`TASKS`, or a :class:`TaskSpec`,
    e.g. from :func:`task_from_config`) that training runs on: the two-player channel
    (:class:`TwoPlayerForce`, then ``InitTracker``) over ``num_envs`` MuJoCo instances in
    lockstep (:class:`MujocoBatchEnv`). The mismatch is changed later through the channel:
    ``find_two_player(env).set_mismatch(...)``.

    Keys: ``"observation"``, ``("user","action")``, ``("adversary","action")`` (a force in
    newtons, present unless ``adversary_force=False``), and per step ``("next","reward")``,
    ``("next","cost")`` = −reward, ``("next","disturbance_cost")`` = ‖w‖².
    ``init_tracker`` adds TorchRL's ``InitTracker`` (``is_init``), which the OU noise
    modules need to reset at episode start. ``body`` / ``arm_joints`` replace the task's
    disturbed body and the joints whose damping the mismatch scales (names are checked
    against the MuJoCo model). ``seed``: an int seeds instance i with ``seed + i``; a
    sequence gives each instance its own seed (seeds trained together: instance i is then
    seeded exactly as a lone run with seed ``seed[i]``). ``device``: where the env's specs
    and TensorDicts live (MuJoCo itself always runs on the CPU).
    """
    task = name if isinstance(name, TaskSpec) else task_spec(name)
    if body is not None:
        task = replace(task, forces=(ForceSite(body, task.forces[0].axes),))
    if arm_joints is not None:
        task = replace(task, arm_joints=tuple(arm_joints))
    if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
        raise bad_value("num_envs", num_envs, "an integer >= 1")
    channel = TwoPlayerForce(task, adversary_force=adversary_force, gear_scale=gear_scale,
                             damping_scale=damping_scale, mass_scale=mass_scale,
                             friction_scale=friction_scale)
    base = MujocoBatchEnv(task, num_envs=num_envs, device=device)
    env = TransformedEnv(base, Compose(channel, *([InitTracker()] if init_tracker else [])))
    try:
        channel._mujoco()  # bodies and joints checked, the mismatch applied, now
    except Exception:
        env.close()
        raise
    if isinstance(seed, Sequence):
        base.set_instance_seeds(seed)
    elif seed is not None:
        env.set_seed(seed)
    return env
