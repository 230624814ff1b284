"""Batched MuJoCo stepping for the evaluation suite, with Gymnasium's numbers.

``BatchedMujoco`` steps many episodes of one task at once on ``mujoco.batch.Batch``
(MuJoCo's native batch: one state row per simulation, stepped on a C thread pool without
the GIL, bit-identical to ``mj_step`` on one ``MjData`` per simulation at any thread
count), and computes every instance's observation and reward in a few numpy operations on
the stacked ``qpos``, ``qvel`` and body positions, instead of one Gymnasium ``step`` per
instance.

What stays Gymnasium's / the env layer's own code:

- the models: each simulation runs on the ``MjModel`` of a ``make_gym_env`` instance whose
  mismatch was set by ``ForceDisturbance.set_mismatch`` (one instance per distinct cell);
- the initial state: each episode is reset by that instance's own ``reset(seed=...)`` (the
  Gymnasium draw from ``np_random``), and its full integration state is copied into the
  batch row with ``mj_getState``;
- the force: written into ``xfrc_applied`` of the instance's ``body_id`` as
  ``ForceDisturbance.step`` does; it persists across steps, as in the env, since nothing
  else writes ``xfrc_applied``.

What is re-expressed here, vectorised, per task (``_TASK_KERNELS``): Gymnasium's
``do_simulation`` (``ctrl[:] = a``, ``mj_step(nstep=frame_skip)``, then
``mj_rnePostConstraint``, which is skipped: it only fills ``cacc``/``cfrc_int``/
``cfrc_ext``, which neither task's observation or reward reads, and which the next step
does not read either), ``_get_obs`` and ``_get_rew``. They are written operation for
operation as in Gymnasium (same dtypes: the action enters the control cost as float32,
same order of additions), and the tests check that observations and costs equal a plain
Gymnasium env's exactly, step by step.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from ..envs import TaskSpec, make_gym_env

try:
    from mujoco.batch import Batch
except ImportError as err:  # pragma: no cover - depends on the installed MuJoCo
    raise ImportError(
        "the evaluation engine needs MuJoCo's native batch, mujoco.batch (MuJoCo >= 3.17; "
        f"tested with 4.0.1); installed: mujoco {mujoco.__version__}"
    ) from err

_INTEGRATION = mujoco.mjtState.mjSTATE_INTEGRATION


def _norm_rows(v: np.ndarray) -> np.ndarray:
    """``np.linalg.norm`` of each row of ``v`` ``[n, 3]``, computed as it computes it.

    ``norm`` of a real vector is ``sqrt(x.dot(x))``; a row-by-row matmul goes through the
    same dot kernel, so the result is bitwise ``np.linalg.norm(v[i])`` (tested).
    """
    return np.sqrt((v[:, None, :] @ v[:, :, None])[:, 0, 0])


def _ctrl_cost(action: np.ndarray) -> np.ndarray:
    """``np.square(action).sum()`` per row, in the action's dtype (float32), as Gymnasium."""
    return np.square(action).sum(axis=1)


@dataclass
class _Kernel:
    """One task's observation and reward from stacked physics fields."""

    observe: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
    reward: Callable[[np.ndarray, np.ndarray], np.ndarray]


def _body(env, name: str) -> int:
    return env.unwrapped.model.body(name).id


def _reacher_kernel(env) -> _Kernel:
    """Gymnasium ``Reacher-v5``: ``_get_obs`` and ``_get_rew`` (reward after the step)."""
    g = env.unwrapped
    tip, target = _body(g, "fingertip"), _body(g, "target")
    w_dist, w_ctrl = g._reward_dist_weight, g._reward_control_weight

    def observe(qpos, qvel, xpos):
        theta = qpos[:, :2]
        vec = xpos[:, tip] - xpos[:, target]
        return np.concatenate(
            [np.cos(theta), np.sin(theta), qpos[:, 2:], qvel[:, :2], vec[:, :2]], axis=1
        )

    def reward(xpos, action):
        vec = xpos[:, tip] - xpos[:, target]
        reward_dist = -_norm_rows(vec) * w_dist
        reward_ctrl = -_ctrl_cost(action) * w_ctrl
        return reward_dist + reward_ctrl

    return _Kernel(observe, reward)


def _pusher_kernel(env) -> _Kernel:
    """Gymnasium ``Pusher-v5``: ``_get_obs`` and ``_get_rew`` (reward after the step)."""
    g = env.unwrapped
    tips, obj, goal = _body(g, "tips_arm"), _body(g, "object"), _body(g, "goal")
    w_near, w_dist = g._reward_near_weight, g._reward_dist_weight
    w_ctrl = g._reward_control_weight

    def observe(qpos, qvel, xpos):
        return np.concatenate(
            [qpos[:, :7], qvel[:, :7], xpos[:, tips], xpos[:, obj], xpos[:, goal]], axis=1
        )

    def reward(xpos, action):
        reward_near = -_norm_rows(xpos[:, obj] - xpos[:, tips]) * w_near
        reward_dist = -_norm_rows(xpos[:, obj] - xpos[:, goal]) * w_dist
        reward_ctrl = -_ctrl_cost(action) * w_ctrl
        return reward_dist + reward_ctrl + reward_near

    return _Kernel(observe, reward)


#: Gymnasium id -> kernel factory. A task not listed here has no fast path.
_TASK_KERNELS = {"Reacher-v5": _reacher_kernel, "Pusher-v5": _pusher_kernel}


def default_physics_threads() -> int:
    """Threads of the batch's pool (the caller's included): the CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


class BatchedMujoco:
    """``num_envs`` simulations of ``task``, reset and stepped together.

    ``reset`` starts up to ``num_envs`` episodes (seed, force, mismatch per episode) and
    returns their observations; ``step`` applies one action per episode and returns the
    observations and costs (−reward) after the step. Observations are float64, as
    Gymnasium's; costs float64.
    """

    def __init__(self, task: TaskSpec, num_envs: int, *, nthread: int | None = None):
        if task.gym_id not in _TASK_KERNELS:
            raise ValueError(f"no batched physics for {task.gym_id} (evaluation.rollout."
                             "make_runner falls back to plain Gymnasium)")
        self.task = task
        self.num_envs = num_envs
        self._cells: dict[tuple[float, float], object] = {}
        nominal = self._cell(1.0, 1.0)
        g = nominal.unwrapped
        self.frame_skip = int(g.frame_skip)
        self.body_id = nominal.body_id
        self.force_dim = nominal.force_dim
        self.obs_dim = nominal.observation_space.shape[0]
        self.act_dim = int(g.model.nu)
        self.kernel = _TASK_KERNELS[task.gym_id](nominal)
        nthread = default_physics_threads() if nthread is None else nthread
        self.batch = Batch(g.model, num_envs, nthread=min(nthread, num_envs))
        self._models = [g.model] * num_envs
        self.batch.set_models(self._models)
        self._state = self.batch.state
        self._ctrl = self.batch.bind("ctrl")
        self._xfrc = self.batch.bind("xfrc_applied")
        self._qpos = self.batch.bind("qpos")
        self._qvel = self.batch.bind("qvel")
        self._xpos = self.batch.bind("xpos")
        self._ids: np.ndarray | None = None
        self._n = 0
        # the kernel tasks never terminate (has_kernel): the interface GymnasiumBatch shares
        self.terminated = np.zeros(num_envs, bool)

    def _cell(self, gear: float, damping: float, mass: float = 1.0, friction: float = 1.0):
        """The ``make_gym_env`` instance of one mismatch cell (made once, then reused)."""
        key = (float(gear), float(damping), float(mass), float(friction))
        env = self._cells.get(key)
        if env is None:
            env = self._cells[key] = make_gym_env(self.task, *key[:2], mass_scale=key[2],
                                                  friction_scale=key[3])
        return env

    def model(self, i: int) -> mujoco.MjModel:
        """The model simulation ``i`` runs on."""
        return self._models[i]

    @property
    def running(self) -> int:
        """Episodes started by the last ``reset`` (simulations ``0..running-1``)."""
        return self._n

    def body_positions(self) -> np.ndarray:
        """``xpos`` of the running episodes, ``[running, nbody, 3]`` (a view)."""
        return self._xpos[: self._n]

    @property
    def xfrc_applied(self) -> np.ndarray:
        """The ``[num_envs, nbody, 6]`` applied wrenches of the batch (read only here)."""
        return self._xfrc

    def reset(
        self,
        reset_seeds: np.ndarray,
        forces: np.ndarray | None,
        gear_scales: np.ndarray,
        damping_scales: np.ndarray,
        mass_scales: np.ndarray | None = None,
        friction_scales: np.ndarray | None = None,
    ) -> np.ndarray:
        """Start ``n = len(reset_seeds)`` episodes in simulations ``0..n-1``; ``[n, obs]``."""
        n = len(reset_seeds)
        if not 1 <= n <= self.num_envs:
            raise ValueError(f"{n} episodes do not fit {self.num_envs} batched envs")
        obs = np.empty((n, self.obs_dim), np.float64)
        models = list(self._models)
        for i in range(n):
            env = self._cell(gear_scales[i], damping_scales[i],
                             1.0 if mass_scales is None else mass_scales[i],
                             1.0 if friction_scales is None else friction_scales[i])
            g = env.unwrapped
            obs[i] = env.reset(seed=int(reset_seeds[i]))[0]
            mujoco.mj_getState(g.model, g.data, self._state[i], _INTEGRATION)
            models[i] = g.model
        if any(a is not b for a, b in zip(models, self._models)):
            self._models = models
            self.batch.set_models(models)
        self._xfrc[:n] = 0.0  # mj_resetData's, copied with the state; set again for clarity
        if forces is not None:
            self._xfrc[:n, self.body_id, : self.force_dim] = forces
        self._n = n
        self._ids = None if n == self.num_envs else np.arange(n, dtype=np.int32)
        return obs

    def set_forces(self, forces: np.ndarray) -> None:
        """Replace the running episodes' forces ``[n, force_dim]`` (newtons) from the next
        step on: a state-dependent adversary sets them before every ``step``."""
        self._xfrc[: self._n, self.body_id, : self.force_dim] = forces

    def step(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One env step of the ``n`` running episodes: ``(obs [n, obs], cost [n])``.

        ``action`` ``[n, act_dim]`` as the policy emits it (float32): Gymnasium computes the
        control cost in the action's own dtype, and so does this.
        """
        n = self._n
        self._ctrl[:n] = action
        self.batch.step(self._ids, nstep=self.frame_skip)
        xpos = self._xpos[:n]
        obs = self.kernel.observe(self._qpos[:n], self._qvel[:n], xpos)
        # SPEC §1 / the env layer: cost = -reward
        return obs, -self.kernel.reward(xpos, action)


class GymnasiumBatch:
    """``BatchedMujoco``'s interface (``reset``, ``set_forces``, ``step``, ``running``,
    ``model``) over one ``make_gym_env`` instance per simulation, stepped in a Python loop:
    the engine of a task without a batched kernel (slower by about the engine's speed-up).

    It plays what the kernel tasks never do: several pushed bodies (the force vector is the
    task's ``force_dim`` components across its sites, as the env's ``step`` takes it) and
    episodes that end early. ``terminated`` (``[running]``) says which episodes have ended;
    an ended episode is not stepped again and its later costs are 0, so a discounted sum
    over the steps stops where the episode did. ``reset_some`` restarts chosen episodes.
    """

    def __init__(self, task: TaskSpec, num_envs: int, *, nthread: int | None = None):
        self.task = task
        self.num_envs = num_envs
        self.envs = [make_gym_env(task) for _ in range(num_envs)]
        first = self.envs[0]
        self.force_dim = task.force_dim
        self.obs_dim = first.observation_space.shape[0]
        self.act_dim = first.action_space.shape[0]
        self._forces = np.zeros((num_envs, self.force_dim))
        self._obs = np.zeros((num_envs, self.obs_dim))
        self.terminated = np.zeros(num_envs, bool)
        self._n = 0

    def model(self, i: int) -> mujoco.MjModel:
        return self.envs[i].unwrapped.model

    @property
    def running(self) -> int:
        return self._n

    def _reset_one(self, i: int, seed: int, scales=(1.0, 1.0, 1.0, 1.0)) -> None:
        env = self.envs[i]
        env.set_mismatch(scales[0], scales[1], mass_scale=scales[2], friction_scale=scales[3])
        self._obs[i] = env.reset(seed=int(seed))[0]
        self.terminated[i] = False

    def reset(self, reset_seeds, forces, gear_scales, damping_scales, mass_scales=None,
              friction_scales=None) -> np.ndarray:
        n = len(reset_seeds)
        if not 1 <= n <= self.num_envs:
            raise ValueError(f"{n} episodes do not fit {self.num_envs} envs")
        ones = np.ones(n)
        scales = [np.asarray(v if v is not None else ones, np.float64)
                  for v in (gear_scales, damping_scales, mass_scales, friction_scales)]
        for i in range(n):
            self._reset_one(i, reset_seeds[i], tuple(float(v[i]) for v in scales))
        self._forces[:] = 0.0
        if forces is not None:
            self._forces[:n] = forces
        self._n = n
        return self._obs[:n].copy()

    def reset_some(self, which: np.ndarray, reset_seeds) -> np.ndarray:
        """Restart episodes ``which`` (nominal model, no force) with ``reset_seeds``; the
        observations of every running episode."""
        for i, seed in zip(which, reset_seeds):
            self._reset_one(int(i), seed)
            self._forces[i] = 0.0
        return self._obs[: self._n].copy()

    def set_forces(self, forces: np.ndarray) -> None:
        self._forces[: self._n] = forces

    def body_positions(self) -> np.ndarray:
        """``xpos`` of the running episodes, ``[running, nbody, 3]``."""
        return np.stack([env.unwrapped.data.xpos for env in self.envs[: self._n]])

    def step(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = self._n
        cost = np.zeros(n)
        for i in range(n):
            if self.terminated[i]:
                continue
            obs, reward, terminated, _, _ = self.envs[i].step(action[i], self._forces[i])
            self._obs[i], cost[i] = obs, -reward
            self.terminated[i] = terminated
        return self._obs[:n].copy(), cost

    def close(self) -> None:
        for env in self.envs:
            env.close()


def has_kernel(task: TaskSpec) -> bool:
    """Whether ``BatchedMujoco`` can play ``task``: a kernel for its model, one pushed body
    whose axes start at x (the engine writes ``xfrc_applied[body, :d]``), no termination."""
    site = task.forces[0]
    return (task.gym_id in _TASK_KERNELS and len(task.forces) == 1 and not task.terminates
            and "xyz".startswith(site.axes))


def make_physics(task: TaskSpec, num_envs: int, *, nthread: int | None = None):
    """The batched engine where ``task`` has a kernel (:func:`has_kernel`), else the
    plain-Gymnasium one; both have ``BatchedMujoco``'s interface."""
    if has_kernel(task):
        return BatchedMujoco(task, num_envs, nthread=nthread)
    return GymnasiumBatch(task, num_envs, nthread=nthread)
