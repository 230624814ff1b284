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
from dataclasses import dataclass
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


@dataclass
class Camera:
    """A free camera on the bodies' centre at their reset pose; ``distance`` in units of
    the largest distance of a body from that centre (the tasks' floors would dwarf a
    model-extent unit)."""

    distance: float = 4.5
    elevation: float = -70.0
    azimuth: float = 90.0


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


def condition_settings(task: TaskSpec, condition: str, *, force=None, gear_scale=1.0,
                       damping_scale=1.0, attack_bound=None) -> dict:
    """What ``condition`` applies: ``force`` (a fixed vector, else the disturbance grid's
    last configuration drawn per episode as the protocol draws it), the scales, or the
    attacker's bound (newtons per axis; None: the task's largest attack bound)."""
    if condition not in CONDITIONS:
        raise bad_value("condition", condition, f"one of {list(CONDITIONS)}")
    out = {"force": None, "config": None, "gear_scale": 1.0, "damping_scale": 1.0,
           "bound": None}
    if condition == "attacked":
        from .attack import check_bound

        out["bound"] = check_bound(task.default_attack_bounds[-1] if attack_bound is None
                                   else attack_bound)
    if condition == "disturbed":
        if force is not None:
            vec = np.asarray(force, np.float64)
            if vec.shape != (task.force_dim,) or not np.all(np.isfinite(vec)):
                raise bad_value("force", list(force), f"{task.force_dim} finite numbers, "
                                f"newtons along {list(task.axis_names)}")
            out["force"] = vec
        else:
            out["config"] = protocol_grid(task, "disturbance")[-1]
    elif condition == "mismatch":
        for key, v in (("gear_scale", gear_scale), ("damping_scale", damping_scale)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < np.inf:
                raise bad_value(key, v, "a number > 0 (1 = nominal)")
        out.update(gear_scale=float(gear_scale), damping_scale=float(damping_scale))
    return out


def render_episodes(policy, env: str | TaskSpec, *, condition: str = "nominal",
                    episodes: int = 1, seed: int = 0, max_steps: int | None = None,
                    width: int = 320, height: int = 240, camera: Camera | None = None,
                    force=None, gear_scale: float = 1.0, damping_scale: float = 1.0,
                    attack_bound: float | None = None, attack_settings=None,
                    gamma: float = 0.99) -> list[Episode]:
    """Play ``episodes`` episodes of ``policy`` on ``env`` under ``condition`` and render
    every env step. ``attacked``: a DDPG force attacker is first trained against the
    policy as the attack protocol trains it (``attack_settings``, an ``AttackSettings``;
    its first attacker seed), then plays the episodes, its force changing every step."""
    import mujoco

    task = as_task(env)
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise bad_value("episodes", episodes, "an integer >= 1")
    if max_steps is not None and (not isinstance(max_steps, int) or max_steps < 1):
        raise bad_value("max_steps", max_steps, "an integer >= 1, or null (whole episodes)")
    for key, v in (("width", width), ("height", height)):
        if not isinstance(v, int) or not 16 <= v <= 1920:
            raise bad_value(key, v, "an integer pixel size in [16, 1920]")
    settings = condition_settings(task, condition, force=force, gear_scale=gear_scale,
                                  damping_scale=damping_scale, attack_bound=attack_bound)
    attacker = None
    if condition == "attacked":
        attacker = _trained_attacker(policy, task, settings["bound"], attack_settings)
    camera = camera or Camera()
    reset_seeds, angles, normals = episode_draws(seed, episodes, task.force_dim)
    if settings["config"] is not None:
        forces = forces_from_draws(task, settings["config"], angles, normals)
    elif settings["force"] is not None:
        forces = np.broadcast_to(settings["force"], (episodes, task.force_dim))
    else:
        forces = np.zeros((episodes, task.force_dim))
    steps = min(task.max_episode_steps, max_steps or task.max_episode_steps)

    gym_env = make_gym_env(task, settings["gear_scale"], settings["damping_scale"])
    model, data = gym_env.unwrapped.model, gym_env.unwrapped.data
    try:
        renderer = mujoco.Renderer(model, height=height, width=width)
    except Exception as exc:  # no usable OpenGL: say which back ends work headless
        gym_env.close()
        raise ConfigError(
            f"MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r} cannot render here ({exc}); "
            f"without a display use MUJOCO_GL=egl (Mesa's libEGL: apt-get install "
            f"libegl1 libegl-mesa0) or MUJOCO_GL=osmesa (apt-get install libosmesa6), set "
            f"before Python starts") from None
    gym_env.reset(seed=int(reset_seeds[0]))
    centre = data.xpos[1:].mean(axis=0)
    spread = max(float(np.linalg.norm(data.xpos[1:] - centre, axis=1).max()), 0.05)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = centre
    cam.distance = camera.distance * spread
    cam.elevation, cam.azimuth = camera.elevation, camera.azimuth
    # the longest arrow of the video as long as the bodies' spread: forces compare within
    # a video, and the caption gives each episode's in newtons
    biggest = max(float(np.linalg.norm(forces, axis=1).max()), task.force_bound)
    if attacker is not None:  # at most the bound on every axis
        biggest = settings["bound"] * np.sqrt(task.force_dim)
    scale = spread / biggest
    bodies = gym_env.body_ids
    sizes = [len(f.axes) for f in task.forces]
    axes = [f.axis_ids for f in task.forces]
    out = []
    device = torch.device("cpu")
    try:
        for i in range(episodes):
            obs, _ = gym_env.reset(seed=int(reset_seeds[i]))
            frames, costs, applied = [], [], []
            for _ in range(steps):
                o = torch.as_tensor(obs, dtype=torch.float32)[None]
                action = _act(policy, o, device)[0]
                w = forces[i] if attacker is None else _attack_force(attacker, o)
                obs, reward, terminated, _, _ = gym_env.step(action, w)
                costs.append(-float(reward))
                applied.append(np.asarray(w, np.float64))
                frames.append(_frame(renderer, data, cam, w, bodies, sizes, axes, scale))
                if terminated:
                    break
            out.append(Episode(frames, np.asarray(applied), float(discounted_cost(
                np.asarray(costs)[None], gamma)[0]), len(costs),
                fps=1.0 / gym_env.unwrapped.dt,
                caption=_caption(task, condition, np.asarray(applied), settings)))
    finally:
        renderer.close()
        gym_env.close()
    return out


def _frame(renderer, data, cam, force, bodies, sizes, axes, scale) -> np.ndarray:
    import mujoco

    width = 0.02 * cam.distance
    renderer.update_scene(data, camera=cam)
    scene = renderer.scene
    start = 0
    for body, size, ids in zip(bodies, sizes, axes):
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
                             tail + scale * vec)
        geom.emission = 0.7  # lit from within: the same yellow whatever the light
        scene.ngeom += 1
    return renderer.render().copy()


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
