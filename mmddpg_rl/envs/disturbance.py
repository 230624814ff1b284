"""The MuJoCo hook: external forces on named bodies, and model mismatch.

Two pieces, each a plain object over one ``MjModel`` so that every env path edits MuJoCo the
same way:

- :class:`ForceWriter` writes the adversary's force vector (one block of axes per pushed
  body, in site order) into ``data.xfrc_applied``;
- :class:`ModelMismatch` scales actuator gear, joint damping, body mass and geom friction
  from the model's nominal values.

:class:`ForceDisturbance` puts both inside a Gymnasium env. It is a Gymnasium wrapper on
purpose: it lives inside each env instance, so it keeps working when envs run in worker
processes. The TorchRL transform (``envs/transform.py``) uses the same two pieces from
inside the worker's env.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence

import gymnasium as gym
import mujoco
import numpy as np

from ..errors import ConfigError, bad_value
from .specs import ForceSite, _unknown_id

_BODY = mujoco.mjtObj.mjOBJ_BODY
_JOINT = mujoco.mjtObj.mjOBJ_JOINT
#: dofs per joint type (mjtJoint: free, ball, slide, hinge)
# (as ints: the model's arrays hold ints, which MuJoCo's enum objects do not compare equal to)
_JOINT_DOFS = {int(mujoco.mjtJoint.mjJNT_FREE): 6, int(mujoco.mjtJoint.mjJNT_BALL): 3,
               int(mujoco.mjtJoint.mjJNT_SLIDE): 1, int(mujoco.mjtJoint.mjJNT_HINGE): 1}
_HINGE_SLIDE = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
#: the actuator transmissions that drive one joint
_JOINT_TRANSMISSIONS = (int(mujoco.mjtTrn.mjTRN_JOINT), int(mujoco.mjtTrn.mjTRN_JOINTINPARENT))
MISMATCH_KEYS = ("gear_scale", "damping_scale", "mass_scale", "friction_scale")


# ---------------------------------------------------------------------------- names
def _model_names(model, kind) -> list:
    """Every name of ``kind`` in the model, an unnamed object shown as its index."""
    n = {_BODY: model.nbody, _JOINT: model.njnt}[kind]
    return [mujoco.mj_id2name(model, kind, i) or i for i in range(n)]


def name_id(model, kind, name: str, what: str) -> int:
    """The id of ``name``; one ``ConfigError`` line listing the model's names if absent."""
    idx = mujoco.mj_name2id(model, kind, name) if isinstance(name, str) else -1
    if idx < 0:
        raise ConfigError(f"{what}={name!r} is not in the MuJoCo model: it has "
                          f"{_model_names(model, kind)}")
    return idx


def actuated_joints(model) -> tuple[int, ...]:
    """The hinge and slide joints an actuator drives, in actuator order (each once)."""
    out: list[int] = []
    for trn, (jid, _) in zip(model.actuator_trntype.tolist(), model.actuator_trnid.tolist()):
        if (trn in _JOINT_TRANSMISSIONS and jid not in out
                and int(model.jnt_type[jid]) in _HINGE_SLIDE):
            out.append(jid)
    return tuple(out)


def joint_dofs(model, joint_ids: Sequence[int]) -> np.ndarray:
    """The dof addresses (rows of ``model.dof_damping``) of ``joint_ids``."""
    dofs = [model.jnt_dofadr[j] + k for j in joint_ids
            for k in range(_JOINT_DOFS[int(model.jnt_type[j])])]
    return np.array(dofs, dtype=np.int64)


# ---------------------------------------------------------------------------- the force
class ForceWriter:
    """Writes a force vector into ``xfrc_applied`` of the pushed bodies.

    Component ``k`` of the vector is the force on ``rows[k]`` along world axis ``cols[k]``
    (newtons, at the body's centre of mass), in the order of ``forces`` and of each site's
    axes. The pushed bodies' other axes and their torques are written as zero on every
    call, so nothing from an earlier step survives in those rows.
    """

    def __init__(self, model, forces: Sequence[ForceSite]):
        forces = tuple(forces)
        if not forces:
            raise bad_value("env.bodies", [], "a non-empty list of body names")
        self.forces = forces
        self.body_ids = np.array([name_id(model, _BODY, f.body, "body") for f in forces],
                                 dtype=np.int64)
        sizes = [len(f.axes) for f in forces]
        self.force_dim = int(sum(sizes))
        site = np.repeat(np.arange(len(forces)), sizes)
        self.rows = self.body_ids[site]  # the xfrc_applied row of each component
        self.cols = np.array([a for f in forces for a in f.axis_ids], dtype=np.int64)
        self._site, self._wrench = site, np.zeros((len(forces), 6), np.float64)
        self._force = np.zeros(self.force_dim, np.float64)

    def write(self, data, force=None) -> float:
        """Apply ``force`` (``None``: zero) until the next call; returns ``||force||^2``.

        Unclipped: the training bound belongs to the adversary policy, and evaluation
        applies forces far above it.
        """
        if force is None:
            self._force[:] = 0.0
        else:
            if not isinstance(force, np.ndarray):
                force = np.asarray(force)
            if force.shape != (self.force_dim,):
                raise ValueError(f"force of shape {force.shape}: this task's is "
                                 f"({self.force_dim},)")
            self._force[:] = force
        self._wrench[self._site, self.cols] = self._force
        data.xfrc_applied[self.body_ids] = self._wrench
        return float(self._force @ self._force)


# ---------------------------------------------------------------------------- mismatch
def check_scales(**scales) -> dict[str, float]:
    """Every scale a finite number > 0, else one ``ConfigError`` line naming it."""
    out = {}
    for key, value in scales.items():
        ok = (isinstance(value, (int, float, np.integer, np.floating))
              and not isinstance(value, bool) and math.isfinite(value) and value > 0)
        if not ok:
            raise bad_value(key, value, "a finite number > 0")
        out[key] = float(value)
    return out


class ModelMismatch:
    """The nominal values of one ``MjModel`` and the mismatch applied from them.

    ``arm_joints``: the joints whose damping ``damping_scale`` scales (SPEC §2: the arm's,
    never a target's or object's slides); ``None``: every hinge/slide joint an actuator
    drives. Each call sets every field from its nominal value, so calls never compound.
    """

    def __init__(self, model, arm_joints: Sequence[str] | None):
        self.model = model
        if arm_joints is None:
            joint_ids = actuated_joints(model)
        else:
            joint_ids = tuple(name_id(model, _JOINT, j, "joint") for j in arm_joints)
        self.arm_dofs = joint_dofs(model, joint_ids)
        self._gear = model.actuator_gear[:, 0].copy()
        self._damping = model.dof_damping.copy()
        self._mass = model.body_mass.copy()
        self._inertia = model.body_inertia.copy()
        self._friction = model.geom_friction[:, 0].copy()
        self.scales = dict.fromkeys(MISMATCH_KEYS, 1.0)

    def apply(self, gear_scale=1.0, damping_scale=1.0, mass_scale=1.0,
              friction_scale=1.0) -> None:
        s = check_scales(gear_scale=gear_scale, damping_scale=damping_scale,
                         mass_scale=mass_scale, friction_scale=friction_scale)
        model = self.model
        if s["mass_scale"] != self.scales["mass_scale"]:
            # A density change: every body's mass and rotational inertia scale together
            # (scaling mass alone would move the bodies' radii of gyration, a shape change).
            model.body_mass[:] = self._mass * s["mass_scale"]
            model.body_inertia[:] = self._inertia * s["mass_scale"]
            # MuJoCo derives constants from the masses at compile time (body_subtreemass,
            # dof_M0, the invweights the constraint solver scales contact softness by,
            # actuator_acc0); recompute them as the compiler would. At nominal mass this
            # reproduces the compiled values bit for bit (checked on every named task).
            # With the nominal gear: a gear change alone never touched them, so they stay a
            # function of the mass scale alone, whatever the order of calls. A scratch
            # MjData: mj_setConst overwrites the state of the data it is given.
            model.actuator_gear[:, 0] = self._gear
            mujoco.mj_setConst(model, mujoco.MjData(model))
        model.actuator_gear[:, 0] = self._gear * s["gear_scale"]
        model.dof_damping[:] = self._damping
        model.dof_damping[self.arm_dofs] = self._damping[self.arm_dofs] * s["damping_scale"]
        # sliding friction only (torsional and rolling stay): RARL's "ground friction";
        # a contact takes the larger of its two geoms' values, so every geom is scaled
        model.geom_friction[:, 0] = self._friction * s["friction_scale"]
        self.scales = s


# ---------------------------------------------------------------------------- the wrapper
class ForceDisturbance(gym.Wrapper):
    """Applies the adversary's force on every step, and the model mismatch.

    ``step(action, force)`` writes ``force`` (length ``force_dim``: each site's axes in
    site order) into ``data.xfrc_applied`` before the physics step (it persists across the
    frame-skip sub-steps). ``info`` carries ``disturbance_cost = ||force||^2`` of the force
    actually applied.
    """

    def __init__(self, env: gym.Env, forces: Sequence[ForceSite],
                 arm_joints: Sequence[str] | None):
        super().__init__(env)
        model = env.unwrapped.model
        self.writer = ForceWriter(model, forces)
        self.mismatch = ModelMismatch(model, arm_joints)
        self.force_dim = self.writer.force_dim
        self.body_ids = self.writer.body_ids
        self.arm_dofs = self.mismatch.arm_dofs

    @property
    def body_id(self) -> int:
        """The first pushed body (the paper's tasks push one)."""
        return int(self.body_ids[0])

    # the scales in force, read as attributes
    gear_scale = property(lambda self: self.mismatch.scales["gear_scale"])
    damping_scale = property(lambda self: self.mismatch.scales["damping_scale"])
    mass_scale = property(lambda self: self.mismatch.scales["mass_scale"])
    friction_scale = property(lambda self: self.mismatch.scales["friction_scale"])

    def set_mismatch(self, gear_scale: float = 1.0, damping_scale: float = 1.0,
                     mass_scale: float = 1.0, friction_scale: float = 1.0) -> None:
        """Scale every actuator's gear, the arm joints' damping, every body's mass and
        inertia, and every geom's sliding friction, from nominal values."""
        self.mismatch.apply(gear_scale, damping_scale, mass_scale, friction_scale)

    def step(self, action, force=None):
        dist = self.writer.write(self.env.unwrapped.data, force)
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["disturbance_cost"] = dist
        return obs, reward, terminated, truncated, info


#: the MuJoCo compiler warnings this process has printed (``_compiler_warning``)
_WARNED: set[str] = set()


def _compiler_warning(message: str) -> None:
    # the evaluation compiles a task's model again for every episode batch and grid cell,
    # so a model's compiler warning (HalfCheetah-v5's deprecated `settotalmass`) came
    # thousands of times into one log: each text is printed once per process
    if message not in _WARNED:
        _WARNED.add(message)
        print(f"WARNING: {message} (MuJoCo's compiler; printed once per process)",
              file=sys.stderr)


def make_mujoco_env(gym_id: str) -> gym.Env:
    """The bare MuJoCo env of ``gym_id`` (no wrappers); a bad id is one ``ConfigError``.

    The checker/order/time-limit wrappers of ``gym.make`` are skipped: they cost more than
    the physics, and the callers keep their own time limit. MuJoCo's warnings while the
    model compiles are printed once per process each, unless the caller installed its own
    warning handler (``mujoco.set_mju_user_warning``), which is left in charge.
    """
    previous = mujoco.get_mju_user_warning()
    # only around the compile, in this thread: the simulation's own warnings (and threads
    # stepping a batch) keep MuJoCo's handler
    mujoco.set_mju_user_warning(previous or _compiler_warning)
    try:
        env = gym.make(gym_id, disable_env_checker=True).unwrapped
    except gym.error.Error:
        raise _unknown_id(gym_id) from None
    finally:
        mujoco.set_mju_user_warning(previous)
    if not isinstance(getattr(env, "model", None), mujoco.MjModel):
        env.close()
        raise _unknown_id(gym_id)
    return env


def make_gym_env(task, gear_scale: float = 1.0, damping_scale: float = 1.0,
                 mass_scale: float = 1.0, friction_scale: float = 1.0) -> ForceDisturbance:
    """A Gymnasium env of ``task`` with the force hook; time limit handled by the caller."""
    env = ForceDisturbance(make_mujoco_env(task.gym_id), task.forces, task.arm_joints)
    env.set_mismatch(gear_scale, damping_scale, mass_scale, friction_scale)
    return env


def check_task(task) -> None:
    """Build the task's model once and resolve its bodies and joints: an unknown id, body
    or joint is one ``ConfigError`` line that names it and lists what the model has."""
    env = make_mujoco_env(task.gym_id)
    try:
        ForceWriter(env.model, task.forces)
        ModelMismatch(env.model, task.arm_joints)
    finally:
        env.close()
