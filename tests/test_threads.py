"""``torch_threads=auto`` (issue 36 item 1): a lone run takes the cores it may run on, runs
at once share them, integers stay what they were, anything else is one line naming it."""

from __future__ import annotations

import os

import pytest
import torch
from omegaconf import OmegaConf

from conftest import compose, run_recipe
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.runtime import (apply_torch_threads, apply_torch_threads_noted, available_cores,
                               check_torch_threads, contention_note, resolve_torch_threads,
                               sweep_share)


@pytest.fixture
def restore_threads():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def test_available_cores_is_the_affinity():
    assert available_cores() == len(os.sched_getaffinity(0))


@pytest.mark.parametrize("cores,jobs,threads", [
    (2, 1, 2), (2, 2, 1), (2, 3, 1), (8, 1, 8), (8, 2, 4), (8, 3, 2), (8, 16, 1), (1, 1, 1),
])
def test_auto_is_the_share_of_the_cores(cores, jobs, threads, monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert resolve_torch_threads("auto", jobs, cores) == threads


@pytest.mark.parametrize("omp,threads", [("1", 1), ("3", 3), ("16", 8), ("0", 8), ("x", 8)])
def test_omp_num_threads_caps_auto_and_nothing_else(omp, threads, monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", omp)
    assert resolve_torch_threads("auto", 1, 8) == threads
    assert resolve_torch_threads(4, 1, 8) == 4  # an integer is the user's own choice


def test_auto_defaults_to_this_process_cores(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert resolve_torch_threads("auto") == available_cores()
    assert resolve_torch_threads("auto", jobs=available_cores() + 1) == 1


@pytest.mark.parametrize("value", [0, 1, 3, 64])
def test_integers_are_taken_as_they_are(value):
    assert resolve_torch_threads(value, jobs=4, cores=2) == value


@pytest.mark.parametrize("value", ["two", "AUTO", "", -1, 1.5, 2.0, True, None, [1]])
def test_bad_values_are_one_line_naming_the_value(value):
    with pytest.raises(ConfigError) as err:
        check_torch_threads(value)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith(f"torch_threads={value!r} is not allowed")
    assert "auto" in msg and "integer >= 0" in msg


def test_a_study_wants_at_least_one_thread():
    with pytest.raises(ConfigError, match=r"torch_threads=0 is not allowed: .*integer >= 1"):
        resolve_torch_threads(0, minimum=1)
    assert resolve_torch_threads(1, jobs=2, minimum=1) == 1


def test_apply_sets_torch_threads(restore_threads, monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert apply_torch_threads("auto", jobs=1, cores=2) == 2 == torch.get_num_threads()
    assert apply_torch_threads(1) == 1 == torch.get_num_threads()
    torch.set_num_threads(2)
    assert apply_torch_threads(0) == 2  # 0: torch's own count is left as it is


def test_a_note_when_threads_start_on_busy_cores():
    """Two threads on two cores that another process keeps busy stall (docs/speed.md)."""
    assert contention_note(1, cores=2, load=9.0) is None  # one thread never waits
    assert contention_note(2, cores=2, load=0.3) is None  # an idle machine
    note = contention_note(2, cores=2, load=1.4)
    assert note and "\n" not in note and "torch_threads=1" in note and "1.4" in note
    assert contention_note(4, cores=8, load=4.0) is None  # a sibling job on the other half
    assert contention_note(4, cores=8, load=6.0)


# --------------------------------------------------------------------------- the configs
def test_auto_is_the_default_and_the_old_default_one_override_away(restore_threads,
                                                                   monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    from mmddpg_rl.validation import validate
    from mmddpg_rl.trainer import _runtime

    cfg = compose([])
    assert cfg.torch_threads == "auto"
    validate(cfg)
    _runtime(cfg)
    assert torch.get_num_threads() == available_cores()
    _runtime(cfg, share=(available_cores(), 2))
    assert torch.get_num_threads() == max(1, available_cores() // 2)
    one = compose(["torch_threads=1"])
    validate(one)
    _runtime(one, share=(8, 1))
    assert torch.get_num_threads() == 1


@pytest.mark.parametrize("value", ["two", "-1", "1.5"])
def test_a_bad_override_is_refused_before_anything_is_built(value):
    from mmddpg_rl.validation import validate

    with pytest.raises(ConfigError, match=r"^torch_threads=.* is not allowed: auto"):
        validate(compose([f"torch_threads={value}"]))


def _hydra(launcher: dict | None, multirun: bool = True):
    from hydra.types import RunMode

    return OmegaConf.create({"mode": RunMode.MULTIRUN if multirun else RunMode.RUN,
                             "launcher": launcher or {}})


def test_a_multirun_share():
    cores = available_cores()
    joblib = "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher"
    assert sweep_share(None) == (cores, 1)
    assert sweep_share(_hydra({"_target_": joblib, "n_jobs": 2}, multirun=False)) == (cores, 1)
    assert sweep_share(_hydra({"_target_": joblib, "n_jobs": 2})) == (cores, 2)
    assert sweep_share(_hydra({"_target_": joblib, "n_jobs": -1})) == (cores, cores)
    assert sweep_share(_hydra({"_target_": joblib, "n_jobs": -(cores + 5)})) == (cores, 1)
    basic = "hydra._internal.core_plugins.basic_launcher.BasicLauncher"
    assert sweep_share(_hydra({"_target_": basic})) == (cores, 1)  # one job after another
    slurm = {"_target_": "hydra_plugins.hydra_submitit_launcher.submitit_launcher."
                         "SlurmLauncher", "cpus_per_task": 1}
    assert sweep_share(_hydra(slurm)) == (1, 1)
    ray = {"_target_": "hydra_plugins.hydra_ray_launcher.ray_launcher.RayLauncher",
           "ray": {"remote": {"num_cpus": 1}}}
    assert sweep_share(_hydra(ray)) == (1, 1)


def test_the_project_launcher_config_gives_each_job_its_share():
    """``hydra/launcher=local_parallel`` (conf/hydra/launcher): two jobs at once."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.types import RunMode

    from conftest import ROOT
    from mmddpg_rl.config_store import register_configs

    register_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = hydra_compose("train", overrides=["hydra/launcher=local_parallel"],
                            return_hydra_config=True)
    hydra = cfg.hydra
    OmegaConf.update(hydra, "mode", RunMode.MULTIRUN, force_add=True)
    cores, jobs = sweep_share(hydra)
    assert (cores, jobs) == (available_cores(), 2)
    assert resolve_torch_threads(cfg.torch_threads, jobs, cores) == max(1, cores // 2)


def test_a_study_and_an_ablation_pass_each_run_its_share():
    from mmddpg_rl.ablation import piece_config, validate_ablation
    from mmddpg_rl.study import run_threads, validate_study

    cores = available_cores()
    study = OmegaConf.create({"jobs": 2, "torch_threads": "auto"})
    assert run_threads(study) == max(1, cores // 2)
    study.torch_threads = 1
    assert run_threads(study) == 1
    base = {"name": "t", "algorithm": "mmddpg", "envs": ["reacher"], "seeds": 2,
            "total_steps": 100, "learning_starts": 10, "eval_episodes": 2, "jobs": 2,
            "torch_threads": "auto", "variants": {"a": ["algo.eps=1e-6"]}, "dry_run": True,
            "mlflow": {"tracking_uri": None, "experiment": "x"}}
    ablation = OmegaConf.create(base)
    validate_ablation(ablation)
    piece = piece_config(ablation, "a", "reacher")
    assert piece.jobs == 1 and piece.torch_threads == max(1, cores // 2)
    for bad in ("x", 0):
        with pytest.raises(ConfigError, match=f"torch_threads={bad!r} is not allowed"):
            validate_ablation(OmegaConf.create({**base, "torch_threads": bad}))
    full = OmegaConf.create({"envs": ["reacher"], "algos": ["ddpg"], "seeds": 1,
                             "total_steps": 10, "jobs": 1, "torch_threads": "many",
                             "name": "t"})
    with pytest.raises(ConfigError, match="torch_threads='many' is not allowed"):
        validate_study(full)


def test_the_note_is_printed_for_auto_on_busy_cores_only(restore_threads, monkeypatch, capsys):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(os, "getloadavg", lambda: (9.0, 9.0, 9.0))
    assert apply_torch_threads_noted("auto", 1, 2) == 2
    assert "torch_threads=1 avoids it" in capsys.readouterr().err
    assert apply_torch_threads_noted(2, 1, 2) == 2  # a number asked for is not questioned
    assert apply_torch_threads_noted("auto", 2, 2) == 1
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("recipe,args", [
    ("evaluate.py", ["checkpoint=nowhere"]),
    ("bundle.py", ["action=attack", "bundle=nowhere"]),
    ("attack_scan.py", ["bundle=nowhere"]),
])
def test_the_evaluating_recipes_take_torch_threads(tmp_path, recipe, args):
    """The attack trains networks: evaluate, bundle attack and the attack scan take the
    setting a study passes each of its jobs, checked before anything is read."""
    bad = run_recipe(recipe, [*args, "torch_threads=two"], cwd=tmp_path, check=False)
    assert bad.returncode == 2 and "torch_threads='two' is not allowed" in bad.stderr, bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    ok = run_recipe(recipe, [*args, "torch_threads=1"], cwd=tmp_path, check=False)
    assert ok.returncode == 2 and "torch_threads" not in ok.stderr  # on to the next check
