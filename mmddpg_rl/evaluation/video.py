"""Watch a policy: episodes of a trained user policy rendered to a GIF or an MP4, headless,
under the protocols' conditions (nominal, a constant force per episode, a model mismatch,
a force attacker trained against the policy), the force drawn as an arrow on the body it
pushes.

The policy acts alone and deterministically, as in every protocol (SPEC §4); the episodes
are the protocol's own (reset seeds and forces of ``sampling.episode_draws``), so episode
``i`` here is episode ``i`` of the evaluation with the same ``seed``.

Rendering uses MuJoCo's own offscreen renderer (``mujoco.Renderer``). Which OpenGL it uses
is fixed when ``mujoco`` is imported, by ``MUJOCO_GL``: ``egl`` or ``osmesa`` without a
display (``recipes/watch.py`` sets it before anything imports MuJoCo).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..envs import TaskSpec, make_gym_env
from ..errors import ConfigError, bad_value
from .grids import as_task, protocol_grid
from .rollout import _act, discounted_cost
from .sampling import episode_draws, forces_from_draws

CONDITIONS = ("nominal", "disturbed", "mismatch", "attacked")
FORMATS = (".gif", ".mp4")
ARROW_RGBA = np.array([1.0, 0.8, 0.0, 1.0], np.float32)  # yellow: the tasks' targets are red
_CPU = torch.device("cpu")  # the policy acts on CPU tensors: the env is one Gymnasium env


@dataclass
class Camera:
    """A free camera on the bodies' centre at their reset pose; ``distance`` in units of
    the largest distance of a body from that centre (the tasks' floors would dwarf a
    model-extent unit)."""

    distance: float = 4.5
    elevation: float = -70.0
    azimuth: float = 90.0


@dataclass
class Filming:
    """How the episodes are filmed: the frames' size in pixels, at most ``max_steps`` env
    steps of each (None: whole episodes), from ``camera``."""

    width: int = 320
    height: int = 240
    max_steps: int | None = None
    camera: Camera = field(default_factory=Camera)

    def check(self) -> None:
        if self.max_steps is not None and (not isinstance(self.max_steps, int)
                                           or self.max_steps < 1):
            raise bad_value("max_steps", self.max_steps,
                            "an integer >= 1, or null (whole episodes)")
        for key, v in (("width", self.width), ("height", self.height)):
            if not isinstance(v, int) or not 16 <= v <= 1920:
                raise bad_value(key, v, "an integer pixel size in [16, 1920]")

    def steps(self, task: TaskSpec) -> int:
        """At most how many steps of ``task`` an episode plays."""
        return min(task.max_episode_steps, self.max_steps or task.max_episode_steps)


@dataclass
class Condition:
    """What the episodes are played under: ``name`` (one of ``CONDITIONS``) and what it
    reads: ``force`` (disturbed), the scales (mismatch), the attacker's bound and training
    (attacked; ``attack_settings`` an ``AttackSettings``, None: its defaults)."""

    name: str = "nominal"
    force: Sequence[float] | None = None
    gear_scale: float = 1.0
    damping_scale: float = 1.0
    attack_bound: float | None = None
    attack_settings: object = None


@dataclass
class Episode:
    frames: list[np.ndarray]
    forces: np.ndarray  # the force of every step, newtons, [steps, force_dim]
    cost: float  # discounted cost, γ = 0.99, over the steps played
    steps: int
    fps: float  # env steps per simulated second: the video plays in real time
    caption: str = ""


def check_output(path: str | Path) -> Path:
    path = Path(path)
    if path.suffix.lower() not in FORMATS:
        raise bad_value("output", str(path), f"a file name ending in one of {list(FORMATS)}")
    return path


def condition_settings(task: TaskSpec, condition: Condition) -> dict:
    """What ``condition`` applies: its ``force`` (a fixed vector, else the disturbance
    grid's last configuration drawn per episode as the protocol draws it), the scales, or
    the attacker's bound (newtons per axis; None: the task's largest attack bound)."""
    name = condition.name
    if name not in CONDITIONS:
        raise bad_value("condition", name, f"one of {list(CONDITIONS)}")
    out = {"force": None, "config": None, "gear_scale": 1.0, "damping_scale": 1.0,
           "bound": None}
    if name == "attacked":
        from .attack import check_bound

        out["bound"] = check_bound(task.default_attack_bounds[-1]
                                   if condition.attack_bound is None else condition.attack_bound)
    if name == "disturbed":
        force = condition.force
        if force is not None:
            vec = np.asarray(force, np.float64)
            if vec.shape != (task.force_dim,) or not np.all(np.isfinite(vec)):
                raise bad_value("force", list(force), f"{task.force_dim} finite numbers, "
                                f"newtons along {list(task.axis_names)}")
            out["force"] = vec
        else:
            out["config"] = protocol_grid(task, "disturbance")[-1]
    elif name == "mismatch":
        for key, v in (("gear_scale", condition.gear_scale),
                       ("damping_scale", condition.damping_scale)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < np.inf:
                raise bad_value(key, v, "a number > 0 (1 = nominal)")
        out.update(gear_scale=float(condition.gear_scale),
                   damping_scale=float(condition.damping_scale))
    return out


def render_episodes(policy, env: str | TaskSpec, condition: Condition | None = None, *,
                    episodes: int = 1, seed: int = 0, filming: Filming | None = None,
                    gamma: float = 0.99) -> list[Episode]:
    """Play ``episodes`` episodes of ``policy`` on ``env`` under ``condition`` (default:
    nominal) and render every env step. ``attacked``: a DDPG force attacker is first
    trained against the policy as the attack protocol trains it (the condition's
    ``attack_settings``; its first attacker seed), then plays the episodes, its force
    changing every step."""
    task = as_task(env)
    condition, filming = condition or Condition(), filming or Filming()
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise bad_value("episodes", episodes, "an integer >= 1")
    filming.check()
    settings = condition_settings(task, condition)
    attacker = None
    if condition.name == "attacked":
        attacker = _trained_attacker(policy, task, settings["bound"], condition.attack_settings)
    reset_seeds, forces = _episode_forces(task, settings, seed, episodes)
    gym_env = make_gym_env(task, settings["gear_scale"], settings["damping_scale"])
    renderer = _renderer(gym_env, filming)
    try:
        gym_env.reset(seed=int(reset_seeds[0]))  # the camera frames episode 0's start
        stage = _stage(renderer, gym_env, task, filming.camera,
                       _biggest_force(task, forces, settings, attacker))
        playing = _Playing(policy, task, gym_env, stage, filming.steps(task), condition.name,
                           settings, attacker, gamma)
        return [playing.episode(int(reset_seeds[i]), forces[i]) for i in range(episodes)]
    finally:
        renderer.close()
        gym_env.close()


def _episode_forces(task: TaskSpec, settings: dict, seed: int,
                    episodes: int) -> tuple[np.ndarray, np.ndarray]:
    """The protocol's reset seeds of episodes 0 .. episodes-1, and each one's constant
    force (``[episodes, force_dim]``; zero but under the disturbed condition)."""
    reset_seeds, angles, normals = episode_draws(seed, episodes, task.force_dim)
    if settings["config"] is not None:
        forces = forces_from_draws(task, settings["config"], angles, normals)
    elif settings["force"] is not None:
        forces = np.broadcast_to(settings["force"], (episodes, task.force_dim))
    else:
        forces = np.zeros((episodes, task.force_dim))
    return reset_seeds, forces


def _renderer(gym_env, filming: Filming):
    """MuJoCo's offscreen renderer on the env's model; the env closed if there is none."""
    import mujoco

    try:
        return mujoco.Renderer(gym_env.unwrapped.model, height=filming.height,
                               width=filming.width)
    except Exception as exc:  # no usable OpenGL: say which back ends work headless
        gym_env.close()
        raise ConfigError(
            f"MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r} cannot render here ({exc}); "
            f"without a display use MUJOCO_GL=egl (Mesa's libEGL: apt-get install "
            f"libegl1 libegl-mesa0) or MUJOCO_GL=osmesa (apt-get install libosmesa6), set "
            f"before Python starts") from None


def _biggest_force(task: TaskSpec, forces: np.ndarray, settings: dict, attacker) -> float:
    """The force, newtons, that the longest arrow of the video stands for: forces compare
    within a video, and the caption gives each episode's in newtons."""
    if attacker is not None:  # at most the bound on every axis
        return settings["bound"] * np.sqrt(task.force_dim)
    return max(float(np.linalg.norm(forces, axis=1).max()), task.force_bound)


@dataclass
class _Stage:
    """What every frame is drawn with: the renderer, the env's state, the camera, and
    each force's body and axes with the arrows' length per newton."""

    renderer: object
    data: object
    cam: object
    bodies: list
    sizes: list[int]
    axes: list
    scale: float

    def frame(self, force) -> np.ndarray:
        """The scene now, each body's part of ``force`` an arrow from its centre of mass."""
        import mujoco

        renderer, data = self.renderer, self.data
        width = 0.02 * self.cam.distance
        renderer.update_scene(data, camera=self.cam)
        scene = renderer.scene
        start = 0
        for body, size, ids in zip(self.bodies, self.sizes, self.axes):
            vec = np.zeros(3)
            vec[list(ids)] = force[start:start + size]
            start += size
            norm = float(np.linalg.norm(vec))
            if norm == 0 or scene.ngeom >= scene.maxgeom:
                continue
            tail = data.xipos[body].copy()  # the force acts at the body's centre of mass
            geom = scene.geoms[scene.ngeom]
            mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3),
                                np.eye(3).ravel(), ARROW_RGBA)
            mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_ARROW, width, tail,
                                 tail + self.scale * vec)
            geom.emission = 0.7  # lit from within: the same yellow whatever the light
            scene.ngeom += 1
        return renderer.render().copy()


def _stage(renderer, gym_env, task: TaskSpec, camera: Camera, biggest: float) -> _Stage:
    """The camera on the bodies' centre at the env's present pose, and a ``biggest`` force
    drawn as long as the bodies' spread around it."""
    import mujoco

    data = gym_env.unwrapped.data
    centre = data.xpos[1:].mean(axis=0)
    spread = max(float(np.linalg.norm(data.xpos[1:] - centre, axis=1).max()), 0.05)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = centre
    cam.distance = camera.distance * spread
    cam.elevation, cam.azimuth = camera.elevation, camera.azimuth
    return _Stage(renderer, data, cam, gym_env.body_ids, [len(f.axes) for f in task.forces],
                  [f.axis_ids for f in task.forces], spread / biggest)


@dataclass
class _Playing:
    """What every episode of one video is played with."""

    policy: object
    task: TaskSpec
    gym_env: object
    stage: _Stage
    steps: int  # at most, per episode
    condition: str
    settings: dict  # condition_settings'
    attacker: object  # None: each episode's constant force
    gamma: float

    def episode(self, reset_seed: int, force: np.ndarray) -> Episode:
        """One episode from ``reset_seed``, pushed by ``force`` every step (by the
        attacker's answer to the observation where there is one), each step rendered."""
        obs, _ = self.gym_env.reset(seed=reset_seed)
        frames, costs, applied = [], [], []
        for _ in range(self.steps):
            o = torch.as_tensor(obs, dtype=torch.float32)[None]
            action = _act(self.policy, o, _CPU)[0]
            w = force if self.attacker is None else _attack_force(self.attacker, o)
            obs, reward, terminated, _, _ = self.gym_env.step(action, w)
            costs.append(-float(reward))
            applied.append(np.asarray(w, np.float64))
            frames.append(self.stage.frame(w))
            if terminated:
                break
        applied = np.asarray(applied)
        return Episode(frames, applied, float(discounted_cost(
            np.asarray(costs)[None], self.gamma)[0]), len(costs),
            fps=1.0 / self.gym_env.unwrapped.dt,
            caption=_caption(self.task, self.condition, applied, self.settings))


def _trained_attacker(policy, task: TaskSpec, bound: float, settings):
    """The attack protocol's attacker against ``policy`` (its first attacker seed)."""
    from dataclasses import replace

    from .attack import AttackSettings, attack

    settings = settings or AttackSettings()
    settings = replace(settings, attacker_seeds=tuple(settings.attacker_seeds)[:1], episodes=1)
    return attack(task, [policy], bound=bound, settings=settings).attacker


def _attack_force(attacker, obs: torch.Tensor) -> np.ndarray:
    with torch.no_grad():
        return attacker(attacker.params, obs.unsqueeze(1)).reshape(-1).numpy().astype(
            np.float64)


def _caption(task: TaskSpec, condition: str, applied: np.ndarray, settings: dict) -> str:
    """``applied``: the force of every step played, ``[steps, force_dim]``."""
    force = applied[0] if len(applied) else np.zeros(task.force_dim)
    if condition == "attacked":
        norms = np.linalg.norm(applied, axis=1) if len(applied) else np.zeros(1)
        return (f"trained attacker, bound {settings['bound']:g} N per axis, force "
                f"{norms.mean():.2f} N on average, {norms.max():.2f} N at most")
    if condition == "disturbed":
        comps = ", ".join(f"{a}={v:+.2f}" for a, v in zip(task.axis_names, force))
        where = (" (grid config " + ", ".join(f"{k}={v:g}" for k, v in settings["config"].items())
                 + ")") if settings["config"] else ""
        return f"constant force {np.linalg.norm(force):.2f} N [{comps}]{where}"
    if condition == "mismatch":
        return f"gear x{settings['gear_scale']:g}, damping x{settings['damping_scale']:g}"
    return "nominal"


def write_video(episodes: list[Episode], path: str | Path, *, fps: float | None = None,
                title: str = "") -> Path:
    """Every episode's frames, one after the other, each with its caption, into ``path``
    (``.gif`` with Pillow; ``.mp4`` needs imageio with its ffmpeg plugin)."""
    from PIL import Image, ImageDraw

    path = check_output(path)
    frames = []
    for k, ep in enumerate(episodes):
        text = f"{title}  episode {k}: {ep.caption}; cost {ep.cost:.2f}".strip()
        for f in ep.frames:
            img = Image.fromarray(f)
            draw = ImageDraw.Draw(img)
            draw.rectangle([0, 0, img.width, 12], fill=(0, 0, 0))
            draw.text((2, 0), text, fill=(255, 255, 255))
            frames.append(img)
    if not frames:
        raise ConfigError("nothing to write: no frames were rendered")
    fps = fps or episodes[0].fps
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        frames[0].save(path, save_all=True, append_images=frames[1:], loop=0,
                       duration=max(20, round(1000 / fps)))
        return path
    try:
        import imageio.v2 as imageio

        with imageio.get_writer(path, fps=fps, macro_block_size=1) as writer:
            for img in frames:
                writer.append_data(np.asarray(img))
    except (ImportError, ValueError, RuntimeError) as exc:
        raise ConfigError(f"output={str(path)!r} cannot be written ({str(exc).splitlines()[0]}"
                          f"): an MP4 needs imageio with ffmpeg (pip install imageio "
                          f"imageio-ffmpeg); output=<name>.gif needs nothing more") from None
    return path
