"""Watching a policy (issue 33): one command renders a published policy's episodes to a GIF,
headless, the force drawn as an arrow; the episodes are the protocol's own (same resets and
forces, so the same costs as the bundle's evaluation); a run of the store gets the video in
its artifacts. Real MuJoCo rendering (EGL or OSMesa), real recipes, a real store."""

from __future__ import annotations

import os
import re

import numpy as np
import pandas as pd
import pytest
from mlflow.tracking import MlflowClient
from PIL import Image, ImageSequence

from conftest import ROOT, only_run, run_recipe, tiny_overrides


def _frames(path) -> list[np.ndarray]:
    with Image.open(path) as img:
        return [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(img)]


def _yellow(frame: np.ndarray) -> int:
    """Pixels of the force arrow's colour (no body of Reacher is yellow)."""
    r, g, b = (frame[..., i].astype(int) for i in range(3))
    return int(((r > 150) & (g > 110) & (b < 60)).sum())


def test_a_published_policy_is_rendered_with_its_force_on_the_protocols_episodes(tmp_path):
    out = tmp_path / "reacher.gif"
    proc = run_recipe("watch.py", ["bundle=results/paper", "run=reacher/mmddpg/seed0",
                                   "condition=disturbed", "width=96", "height=72",
                                   f"output={out}"], cwd=tmp_path)
    frames = _frames(out)
    assert len(frames) == 50 and frames[0].shape == (72, 96, 3)  # one whole episode
    assert len({f.tobytes() for f in frames}) > 40  # the arm moves
    assert min(_yellow(f) for f in frames) > 0  # the force's arrow in every frame
    # episode 0 of the disturbance grid's last configuration, as the bundle's evaluation
    # played it: the same discounted cost
    cost = float(re.search(r"episode 0: .*mean_magnitude=5, std=2.*discounted cost "
                           r"([0-9.]+)", proc.stdout).group(1))
    table = pd.read_parquet(ROOT / "results/paper/runs/reacher/mmddpg/seed0/"
                            "disturbance_episodes.parquet")
    row = table[(table.mean_magnitude == 5) & (table["std"] == 2) & (table.episode == 0)]
    assert abs(cost - float(row.discounted_cost.iloc[0])) < 5e-4


def test_a_trained_run_gets_its_video_nominal_without_an_arrow(tmp_path, store):
    run_recipe("train.py", ["algo=ddpg", *tiny_overrides(tmp_path, store, total_steps=100,
                                                           learning_starts=50)], cwd=tmp_path)
    _, run = only_run(store)
    out = tmp_path / "nominal.gif"
    proc = run_recipe("watch.py", [f"run_id={run.info.run_id}", f"mlflow.tracking_uri={store}",
                                   "max_steps=4", "width=64", "height=48", f"output={out}"],
                      cwd=tmp_path)
    frames = _frames(out)
    assert len(frames) == 4 and max(_yellow(f) for f in frames) == 0
    assert f"logged to run {run.info.run_id} as videos/nominal.gif" in proc.stdout
    logged = MlflowClient(tracking_uri=store).list_artifacts(run.info.run_id, "videos")
    assert [a.path for a in logged] == ["videos/nominal.gif"]


def _watch_recipe():
    """recipes/watch.py as a module (in-process: the errors below come before MuJoCo
    renders anything)."""
    import importlib.util
    import sys

    if str(ROOT / "recipes") not in sys.path:  # as `python recipes/watch.py` has it
        sys.path.insert(0, str(ROOT / "recipes"))
    spec = importlib.util.spec_from_file_location("watch_recipe", ROOT / "recipes" / "watch.py")
    module = importlib.util.module_from_spec(spec)
    before = dict(os.environ)
    try:
        spec.loader.exec_module(module)
    finally:  # the recipe picks MuJoCo's OpenGL for its own process, not for this worker:
        # left set (MUJOCO_GL, and PYOPENGL_PLATFORM by MuJoCo's renderer), every later
        # recipe run here would differ from the zygote's environment and run as a plain
        # subprocess (conftest._Zygote.serves), 7 s of imports each
        os.environ.clear()
        os.environ.update(before)
    return module


def test_bad_watch_settings_are_one_line_errors():
    from hydra import compose, initialize_config_dir

    from mmddpg_rl.errors import ConfigError

    recipe = _watch_recipe()
    cases = [(["bundle=results/paper", "run=reacher/mmddpg"], "run='reacher/mmddpg'"),
             (["bundle=results/paper", "run=reacher/mmddpg/seed0", "output=x.avi"],
              "output='x.avi' is not allowed"),
             (["bundle=results/paper", "run=reacher/mmddpg/seed0", "condition=attack"],
              "condition='attack' is not allowed"),
             (["bundle=results/paper", "run=reacher/mmddpg/seed0", "condition=attacked",
               "attack.steps=10", "attack.learning_starts=20"],
              "attack.learning_starts=20 is not allowed"),
             (["bundle=results/paper", "run=reacher/mmddpg/seed0", "condition=disturbed",
               "force=[1.0]"], "force=[1.0] is not allowed: 2 finite numbers"),
             (["run=reacher/mmddpg/seed0"], "give exactly one of run_id=, checkpoint= or "
                                            "bundle=")]
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        for overrides, says in cases:
            cfg = compose("watch", overrides=overrides)
            with pytest.raises(ConfigError) as err:
                recipe.watch(cfg)
            assert says in str(err.value) and "\n" not in str(err.value), str(err.value)


def test_a_trained_attacker_pushes_and_its_arrow_follows_it(tmp_path):
    """condition=attacked trains the attack protocol's attacker against the policy first
    (a tiny budget here), then plays it: a force every step, within its bound."""
    out = tmp_path / "attacked.gif"
    proc = run_recipe("watch.py", ["bundle=results/paper", "run=reacher/ddpg/seed1",
                                   "condition=attacked", "attack.bound=50",
                                   "attack.steps=120", "attack.learning_starts=60",
                                   "max_steps=6", "width=96", "height=72", f"output={out}"],
                      cwd=tmp_path)
    said = re.search(r"trained attacker, bound 50 N per axis, force ([0-9.]+) N on average, "
                     r"([0-9.]+) N at most", proc.stdout)
    assert said and 0 < float(said.group(1)) <= float(said.group(2)) <= 50 * 2 ** 0.5 + 1e-6
    frames = _frames(out)
    assert len(frames) == 6 and min(_yellow(f) for f in frames) > 0
