"""A task's definition: what is keyed by task name (gym id, pushed bodies, force axes and
bound, damping joints, termination, the protocols' grids, attack bounds, labels).

Each task is one YAML file, ``conf/env/<name>.yaml`` (the Hydra ``env`` group, so the same
file configures training): the registry :data:`TASKS` is read from those files, and
:func:`task_from_config` builds a task from a run's own ``env`` config (a stored run config,
or ``env=mujoco env.id=Ant-v5 env.bodies=[torso] ...`` for any Gymnasium MuJoCo id). Names
in a definition are checked against the MuJoCo model by :func:`check_task`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..errors import ConfigError, bad_value
import gymnasium as gym
from omegaconf import OmegaConf

#: Where the task definitions live: the Hydra ``env`` group.
TASK_DIR = Path(__file__).resolve().parents[2] / "conf" / "env"
AXES = "xyz"
#: The force protocol's shapes (docs/evaluation.md): ``magnitude`` draws a direction
#: uniformly on the unit circle of a 2-D force, then ``w ~ N(m·u, σ²·I₂)``; ``axis_std``
#: draws ``w ~ N(0, diag(σ²))`` with one σ per force axis (in newtons, or in units of the
#: task's bound with ``relative: true``).
DISTURBANCE_KINDS = ("magnitude", "axis_std")
#: SPEC §4's mismatch grid (every task unless its definition says otherwise).
GEAR_SCALES = (0.5, 0.8, 1.0, 1.2, 1.5)
DAMPING_SCALES = (0.2, 0.5, 1.0, 2.0, 5.0)
#: RARL's test conditions (Pinto et al. 2017, Fig. 4): body mass and ground friction scaled.
MASS_SCALES = (0.5, 0.75, 1.0, 1.25, 1.5)
FRICTION_SCALES = (0.5, 0.75, 1.0, 1.25, 1.5)


@dataclass(frozen=True)
class ForceSite:
    """A body the adversary pushes, and the world axes of that push (a subset of ``xyz``)."""

    body: str
    axes: str = "xyz"

    def __post_init__(self):
        if (not isinstance(self.axes, str) or not self.axes
                or any(a not in AXES for a in self.axes) or len(set(self.axes)) != len(self.axes)):
            raise bad_value("env.force_axes", self.axes,
                            "distinct letters of 'xyz', e.g. 'xz' (one string per body)")

    @property
    def axis_ids(self) -> tuple[int, ...]:
        return tuple(AXES.index(a) for a in self.axes)


@dataclass(frozen=True)
class DisturbanceGrid:
    kind: str = "axis_std"
    means: tuple[float, ...] = ()  # magnitude: m (N)
    stds: tuple[float, ...] = ()  # magnitude: σ (N)
    axis_stds: tuple[tuple[float, ...], ...] = ()  # axis_std: one σ per force axis
    relative: bool = False  # axis_std: σ in units of the task's force bound


#: The simple state-feedback attackers' kinds (docs/attack.md, "The worst case"): each step
#: a direction ``d`` from the current state, and the force ``bound · sign(d)`` on every pushed
#: axis (the corner of the box that pushes furthest along ``d``).
#: ``away``: ``d = Σ weight · (x_from − x_to) / |x_from − x_to|`` over ``terms`` (one term:
#: push ``from`` away from ``to``; the cost's own distance terms: along its gradient);
#: ``against_velocity`` / ``along_velocity``: ``d = ∓ v(body)``, the body's world velocity.
FAMILY_KINDS = ("away", "against_velocity", "along_velocity")
#: Conditions of the attack protocol that no family member may be named.
RESERVED_CONDITIONS = ("nominal", "random", "attacker", "worst")


@dataclass(frozen=True)
class AwayTerm:
    """One term of an ``away`` member: ``weight · unit(x_from − x_to)``."""

    source: str  # the body pushed away (``from`` in the YAML)
    target: str  # the body it is pushed away from (``to``)
    weight: float = 1.0


@dataclass(frozen=True)
class FamilyMember:
    """One simple state-feedback attacker of the task (``attack_family`` in its YAML)."""

    name: str
    kind: str
    terms: tuple[AwayTerm, ...] = ()  # away
    body: str = ""  # against_velocity / along_velocity
    note: str = ""  # what it does, in words (docs and captions)

    @property
    def bodies(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys([b for t in self.terms for b in (t.source, t.target)]
                                   + ([self.body] if self.body else [])))


@dataclass(frozen=True)
class TaskSpec:
    name: str
    gym_id: str
    max_episode_steps: int
    forces: tuple[ForceSite, ...]
    force_bound: float  # training bound on each force axis, newtons
    # joints whose damping the mismatch protocol scales (SPEC §2: the arm's, never a
    # target's or object's slide joints); None: every joint an actuator drives
    arm_joints: tuple[str, ...] | None
    terminates: bool = False  # episodes may end before the time limit (unhealthy states)
    # rewards mostly > 0 (alive bonus, forward speed), so cost = −reward < 0: MMDDPG's
    # normaliser then divides by |M1| (docs/design.md)
    positive_rewards: bool = False
    label: str = ""
    disturbance: DisturbanceGrid = field(default_factory=DisturbanceGrid)
    gear_scales: tuple[float, ...] = GEAR_SCALES
    damping_scales: tuple[float, ...] = DAMPING_SCALES
    mass_scales: tuple[float, ...] = MASS_SCALES
    friction_scales: tuple[float, ...] = FRICTION_SCALES
    attack_bounds: tuple[float, ...] = ()  # N per force axis; () : 1, 2 and 4 × force_bound
    scan_bounds: tuple[float, ...] = ()  # the attack scan's; () : 0.5 … 16 × force_bound
    # the simple state-feedback attackers the attack protocol plays beside the trained one
    # (docs/attack.md); None: one member, against the first pushed body's velocity
    attack_family: tuple[FamilyMember, ...] | None = None

    @property
    def body(self) -> str:
        """The first pushed body (the paper's tasks push one)."""
        return self.forces[0].body

    @property
    def force_dim(self) -> int:
        return sum(len(f.axes) for f in self.forces)

    @property
    def axis_names(self) -> tuple[str, ...]:
        """One name per force component: ``x`` … for one body, ``<body>_x`` … for several."""
        if len(self.forces) == 1:
            return tuple(self.forces[0].axes)
        return tuple(f"{f.body}_{a}" for f in self.forces for a in f.axes)

    @property
    def default_attack_bounds(self) -> tuple[float, ...]:
        return self.attack_bounds or tuple(k * self.force_bound for k in (1.0, 2.0, 4.0))

    @property
    def default_scan_bounds(self) -> tuple[float, ...]:
        return self.scan_bounds or tuple(
            k * self.force_bound for k in (0.5, 1.0, 2.0, 4.0, 8.0, 16.0))

    @property
    def family(self) -> tuple[FamilyMember, ...]:
        """The task's ``attack_family`` (by default: push against the first pushed body's
        velocity, the one member every task can play)."""
        if self.attack_family is not None:
            return self.attack_family
        return (FamilyMember("against_velocity", "against_velocity", body=self.body,
                             note=f"push against the velocity of {self.body}"),)

    @property
    def display(self) -> str:
        return self.label or self.gym_id


# ------------------------------------------------------------------ building
_DEFINITION_KEYS = ("id", "max_episode_steps", "bodies", "force_axes", "force_bound",
                    "arm_joints", "terminates", "positive_rewards", "label", "disturbance", "gear_scales",
                    "damping_scales", "mass_scales", "friction_scales", "attack_bounds",
                    "scan_bounds", "attack_family")


def _floats(key: str, value, *, positive: bool = False) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise bad_value(key, value, "a list of numbers") from None
    if positive and (not out or any(not (v > 0 and v < float("inf")) for v in out)):
        raise bad_value(key, list(value), "a non-empty list of finite numbers > 0")
    return out


_NAME_CHARS = set("abcdefghijklmnopqrstuvwxyz0123456789_")


def _family(value) -> tuple[FamilyMember, ...]:
    """``attack_family`` of a definition: a list of members, each a mapping with ``name``,
    ``kind`` and the kind's keys (``terms`` of ``{from, to, weight}`` for ``away``, ``body``
    for the velocity kinds), optional ``note``. Body names are checked against the MuJoCo
    model when the family is played (``evaluation.attack_family``)."""
    if isinstance(value, (str, bytes, Mapping)) or not hasattr(value, "__iter__"):
        raise bad_value("env.attack_family", value, "a list of members ({name, kind, ...})")
    out, names = [], set()
    for i, m in enumerate(value):
        key = f"env.attack_family[{i}]"
        if not isinstance(m, Mapping):
            raise bad_value(key, m, "a mapping {name, kind, ...}")
        name, kind = m.get("name"), m.get("kind")
        if (not isinstance(name, str) or not name or len(name) > 48
                or set(name) - _NAME_CHARS):
            raise bad_value(f"{key}.name", name, "a name of lower-case letters, digits and _")
        if name in RESERVED_CONDITIONS or name in names:
            raise bad_value(f"{key}.name", name, "a name no other member and none of the "
                            f"protocol's conditions {list(RESERVED_CONDITIONS)} has")
        names.add(name)
        if kind not in FAMILY_KINDS:
            raise bad_value(f"{key}.kind", kind, f"one of {list(FAMILY_KINDS)}")
        allowed = {"name", "kind", "note"} | ({"terms"} if kind == "away" else {"body"})
        extra = sorted(set(m) - allowed)
        if extra:
            raise bad_value(f"{key}.{extra[0]}", m[extra[0]], f"keys from {sorted(allowed)} "
                            f"(a member of kind {kind})")
        note = str(m.get("note") or "")
        if kind == "away":
            terms = m.get("terms")
            if isinstance(terms, (str, bytes, Mapping)) or not terms:
                raise bad_value(f"{key}.terms", terms, "a non-empty list of {from, to, weight}")
            parsed = []
            for j, t in enumerate(terms):
                tk = f"{key}.terms[{j}]"
                if not isinstance(t, Mapping) or set(t) - {"from", "to", "weight"}:
                    raise bad_value(tk, t, "a mapping {from: <body>, to: <body>, weight: <number>}")
                src, dst, w = t.get("from"), t.get("to"), t.get("weight", 1.0)
                for k2, b in (("from", src), ("to", dst)):
                    if not isinstance(b, str) or not b:
                        raise bad_value(f"{tk}.{k2}", b, "a body name of the task's model")
                if src == dst:
                    raise bad_value(f"{tk}.to", dst, f"a body other than from={src!r}")
                if (isinstance(w, bool) or not isinstance(w, (int, float))
                        or not 0 < w < float("inf")):
                    raise bad_value(f"{tk}.weight", w, "a finite number > 0")
                parsed.append(AwayTerm(src, dst, float(w)))
            out.append(FamilyMember(name, kind, terms=tuple(parsed), note=note))
        else:
            body = m.get("body")
            if not isinstance(body, str) or not body:
                raise bad_value(f"{key}.body", body, "a body name of the task's model")
            out.append(FamilyMember(name, kind, body=body, note=note))
    if not out:
        raise bad_value("env.attack_family", [], "one member or more (or leave it out)")
    return tuple(out)


def _grid(value: Mapping | None, force_dim: int) -> DisturbanceGrid:
    if not value:
        # any task: zero-mean forces of 0.5, 1 and 2 times the training bound on every axis
        return DisturbanceGrid("axis_std", axis_stds=((0.5,), (1.0,), (2.0,)), relative=True)
    kind = value.get("kind", "axis_std")
    if kind not in DISTURBANCE_KINDS:
        raise bad_value("env.disturbance.kind", kind, f"one of {list(DISTURBANCE_KINDS)}")
    if kind == "magnitude":
        if force_dim != 2:
            raise bad_value("env.disturbance.kind", kind,
                            f"'axis_std' for a force of {force_dim} axes (magnitude is 2-D)")
        return DisturbanceGrid(kind, means=_floats("env.disturbance.means", value["means"]),
                               stds=_floats("env.disturbance.stds", value["stds"]))
    rows = tuple(_floats("env.disturbance.axis_stds", r) for r in value.get("axis_stds", ()))
    if not rows or any(len(r) not in (1, force_dim) for r in rows):
        raise bad_value("env.disturbance.axis_stds", [list(r) for r in rows],
                        f"a non-empty list of rows of 1 or {force_dim} stds (one per axis)")
    return DisturbanceGrid(kind, axis_stds=rows, relative=bool(value.get("relative", False)))


def task_from_definition(name: str, d: Mapping[str, Any]) -> TaskSpec:
    """A task from its definition's keys (those of ``conf/env/<name>.yaml``)."""
    gym_id = d.get("id")
    if not isinstance(gym_id, str) or not gym_id:
        raise bad_value("env.id", gym_id, "a Gymnasium MuJoCo id, e.g. 'Hopper-v5'")
    bodies = d.get("bodies")
    if not bodies or isinstance(bodies, str):
        raise bad_value("env.bodies", bodies, "a non-empty list of body names, e.g. [torso]")
    axes = d.get("force_axes") or ["xyz"]
    axes = [axes] if isinstance(axes, str) else list(axes)
    if len(axes) == 1:
        axes = axes * len(bodies)
    if len(axes) != len(bodies):
        raise bad_value("env.force_axes", axes, f"one string per body ({len(bodies)}) or one "
                        "for all")
    forces = tuple(ForceSite(str(b), str(a)) for b, a in zip(bodies, axes))
    if len({f.body for f in forces}) != len(forces):
        raise bad_value("env.bodies", list(bodies), "distinct body names")
    bound = d.get("force_bound")
    if isinstance(bound, bool) or not isinstance(bound, (int, float)) or not 0 < bound < float(
            "inf"):
        raise bad_value("env.force_bound", bound, "a finite number of newtons > 0")
    steps = d.get("max_episode_steps")
    if steps is None:
        steps = _registered_steps(gym_id)
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise bad_value("env.max_episode_steps", steps, "an integer >= 1")
    joints = d.get("arm_joints")
    force_dim = sum(len(a) for a in axes)
    out = TaskSpec(
        name=name, gym_id=gym_id, max_episode_steps=steps, forces=forces,
        force_bound=float(bound),
        arm_joints=None if joints is None else tuple(str(j) for j in joints),
        terminates=bool(d.get("terminates") or False),
        positive_rewards=bool(d.get("positive_rewards") or False),
        label=str(d.get("label") or ""),
        disturbance=_grid(d.get("disturbance"), force_dim),
    )
    grids = {k: _floats(f"env.{k}", d[k], positive=True) for k in
             ("gear_scales", "damping_scales", "mass_scales", "friction_scales")
             if d.get(k) is not None}
    bounds = {k: _floats(f"env.{k}", d[k], positive=True) for k in
              ("attack_bounds", "scan_bounds") if d.get(k)}
    family = d.get("attack_family")
    extra = {} if family is None else {"attack_family": _family(family)}
    return replace(out, **grids, **bounds, **extra)


def _registered_steps(gym_id: str) -> int:

    try:
        spec = gym.spec(gym_id)
    except gym.error.Error:
        raise _unknown_id(gym_id) from None
    if spec.max_episode_steps is None:
        raise bad_value("env.max_episode_steps", None, f"an integer >= 1 ({gym_id} sets none)")
    return int(spec.max_episode_steps)


def _unknown_id(gym_id: str) -> ConfigError:

    mujoco_ids = sorted(k for k, s in gym.registry.items()
                        if "mujoco" in str(s.entry_point) and k.endswith("-v5"))
    return bad_value("env.id", gym_id, f"a Gymnasium MuJoCo id, e.g. one of {mujoco_ids}")


def _load_definitions() -> dict[str, dict[str, Any]]:

    out = {}
    for path in sorted(TASK_DIR.glob("*.yaml")):
        d = OmegaConf.to_container(OmegaConf.load(path), resolve=False)
        if d.get("id") not in (None, "???"):  # the generic `mujoco` config: the user names it
            out[d.get("name", path.stem)] = {k: d[k] for k in _DEFINITION_KEYS if k in d}
    return out


_DEFINITIONS = _load_definitions()
#: Every named task, from ``conf/env/*.yaml``.
TASKS: dict[str, TaskSpec] = {n: task_from_definition(n, d) for n, d in _DEFINITIONS.items()}


def task_spec(name: str) -> TaskSpec:
    try:
        return TASKS[name]
    except KeyError:
        raise bad_value("env", name, f"one of {sorted(TASKS)}, or env=mujoco env.id=<any "
                        "Gymnasium MuJoCo id>") from None


def task_from_config(env_cfg: Mapping[str, Any]) -> TaskSpec:
    """The task a run's ``env`` config describes: its named task's definition with every
    non-null definition key of the config on top. Old run configs hold only ``name``,
    ``body``, ``arm_joints`` and the scales; new ones (and ``env=mujoco``) the definition."""
    name = env_cfg.get("name")
    d: dict[str, Any] = dict(_DEFINITIONS.get(name, {}))
    if not d and not env_cfg.get("id"):
        task_spec(name)  # raises: an unknown name, and no id to build a task from
    d.update({k: env_cfg[k] for k in _DEFINITION_KEYS
              if k in env_cfg and env_cfg[k] is not None})
    if env_cfg.get("body"):  # the single-body override of the paper's tasks (`env.body=`)
        axes = d.get("force_axes") or ["xyz"]
        d["bodies"], d["force_axes"] = [env_cfg["body"]], [axes if isinstance(axes, str)
                                                           else axes[0]]
    return task_from_definition(name or _name_of(d["id"]), d)


def _name_of(gym_id: str) -> str:
    return gym_id.split("-")[0].lower()
