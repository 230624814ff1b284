"""Watch a policy: render episodes of a trained user policy to a GIF or MP4, headless.

`python recipes/watch.py run_id=<mlflow run id>` (a run trained here, or one imported from a
bundle), `checkpoint=<dir>`, or a published policy:
`python recipes/watch.py bundle=results/paper run=reacher/mmddpg/seed0` (its runs/<env>/<algo>/seed<k>).
`condition=disturbed` (a constant force per episode, drawn as an arrow; `force=[1.0,0.0]`
fixes it), `condition=mismatch gear_scale=0.5 damping_scale=2`, `condition=attacked` (a force
attacker trained against the policy first: `attack.bound=`, `attack.steps=`); `episodes=3`,
`output=reacher.mp4`. A run of the store gets the video in its artifacts (`videos/`).
"""

import ctypes.util
import os
import sys

# MuJoCo picks its OpenGL when it is imported: without a display, EGL (Mesa's, software
# rendering where there is no GPU) or else OSMesa, before anything imports MuJoCo
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl" if ctypes.util.find_library("EGL") else "osmesa"

from pathlib import Path  # noqa: E402

import hydra  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402

from mmddpg_rl.config import PROJECT_ROOT  # noqa: E402
from mmddpg_rl.config_store import register_configs  # noqa: E402
from mmddpg_rl.errors import ConfigError  # noqa: E402
from mmddpg_rl.tracking import tracking_uri  # noqa: E402
from published import published  # noqa: E402  (recipes/published.py)


register_configs()


def resolve(cfg: DictConfig):
    """``(actor, env config, label, run id or None)`` of the policy the config names."""
    from mmddpg_rl.run_evaluation import resolve_policy
    from mmddpg_rl.tracking import open_store, retry

    given = [k for k in ("run_id", "checkpoint", "bundle") if cfg[k] is not None]
    if len(given) != 1:
        raise ConfigError(f"give exactly one of run_id=, checkpoint= or bundle= (given: "
                          f"{given or 'none'})")
    if cfg.bundle is not None:
        return (*published(cfg.bundle, cfg.run), None)
    if cfg.run_id is not None:
        client = open_store(tracking_uri(cfg.mlflow.tracking_uri))
        try:
            tags = retry(client.get_run, cfg.run_id).data.tags
        except Exception:
            raise ConfigError(f"run_id={cfg.run_id!r} is not allowed: a run of the store "
                              f"{tracking_uri(cfg.mlflow.tracking_uri)}") from None
        if tags.get("imported_from"):  # a published run: its policy is in its bundle
            actor, env, label = published(tags["imported_from"],
                                          f"{tags['env']}/{tags['algo']}/seed{tags['seed']}")
            return actor, env, label, cfg.run_id
    actor, meta = resolve_policy(run_id=cfg.run_id, checkpoint=cfg.checkpoint,
                                 uri=cfg.mlflow.tracking_uri)
    c = meta["config"]
    return actor, c["env"], f"{c['env']['name']}-{c['algo']['name']}-seed{c['seed']}", cfg.run_id


def watch(cfg: DictConfig) -> tuple[Path, list, str | None]:
    from mmddpg_rl.evaluation.video import (Camera, Condition, Filming, check_output,
                                            render_episodes, write_video)
    from mmddpg_rl.run_evaluation import run_env

    from mmddpg_rl.evaluation.video import CONDITIONS
    from mmddpg_rl.errors import bad_value

    if cfg.output is not None:
        check_output(cfg.output)  # a bad name fails before any work
    if cfg.condition not in CONDITIONS:
        raise bad_value("condition", cfg.condition, f"one of {list(CONDITIONS)}")
    attack_settings = None
    if cfg.condition == "attacked":  # checked before any work, as the protocol checks it
        from mmddpg_rl.evaluation.attack import AttackSettings

        attack_settings = AttackSettings(steps=cfg.attack.steps,
                                         learning_starts=cfg.attack.learning_starts)
        attack_settings.check()
    actor, env_cfg, label, run_id = resolve(cfg)
    env = run_env(env_cfg)
    condition = Condition(cfg.condition, None if cfg.force is None else list(cfg.force),
                          cfg.gear_scale, cfg.damping_scale, cfg.attack.bound, attack_settings)
    filming = Filming(cfg.width, cfg.height, cfg.max_steps,
                      Camera(**OmegaConf.to_container(cfg.camera)))
    episodes = render_episodes(actor, env, condition, episodes=cfg.episodes, seed=cfg.seed,
                               filming=filming)
    output = Path(cfg.output or PROJECT_ROOT / "outputs" / "watch" /
                  f"{label}-{cfg.condition}.gif")
    path = write_video(episodes, output, fps=cfg.fps, title=f"{label}, {cfg.condition}")
    logged = None
    if run_id is not None and cfg.log:
        from mmddpg_rl.tracking import open_store, retry

        client = open_store(tracking_uri(cfg.mlflow.tracking_uri))
        retry(client.log_artifact, run_id, str(path), "videos")
        logged = f"videos/{path.name}"
    return path, episodes, logged


@hydra.main(version_base="1.3", config_path="../conf", config_name="watch")
def main(cfg: DictConfig) -> None:
    import logging

    logging.getLogger("OpenGL").setLevel(logging.WARNING)  # PyOpenGL's "no accelerate" note
    try:
        path, episodes, logged = watch(cfg)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    for k, ep in enumerate(episodes):
        print(f"episode {k}: {ep.caption}; {ep.steps} steps, discounted cost {ep.cost:.3f}")
    frames = sum(len(ep.frames) for ep in episodes)
    print(f"wrote {path} ({frames} frames)" +
          (f"; logged to run {cfg.run_id} as {logged}" if logged else ""))


if __name__ == "__main__":
    main()
