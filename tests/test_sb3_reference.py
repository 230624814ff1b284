"""SB3's DDPG and TD3 as the reference for a bundle's own runs (mmddpg_rl/sb3_reference.py):
SB3 is built with the run's settings, its actor is played as SB3 acts, and the recipe trains,
resumes and reports on the tiny study's bundle."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch
from omegaconf import OmegaConf

from conftest import compose, run_recipe
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.claims import check_claims, markdown
from mmddpg_rl.report import fmt_num
from mmddpg_rl.sb3_reference import (CSV, _Scaled, compare_reference, read_provenance,
                                     reference_markdown, reference_runs, reference_table,
                                     sb3_model, sb3_settings, settings_hash)



def _run_config(algo: str, *extra: str) -> dict:
    cfg = compose(["env=reacher", f"algo={algo}", "learning_starts=123", "batch_size=64",
                   "buffer_size=1000", *extra])
    return OmegaConf.to_container(cfg, resolve=True)


@pytest.mark.parametrize("algo", ["ddpg", "td3"])
def test_sb3_is_built_with_the_runs_own_settings(algo):
    import gymnasium as gym

    s = sb3_settings(_run_config(algo))
    env = gym.make("Reacher-v5")
    model = sb3_model(s, env, seed=0)
    assert (model.learning_starts, model.batch_size, model.buffer_size) == (123, 64, 1000)
    assert (model.tau, model.gamma, model.gradient_steps) == (0.005, 0.99, 1)
    assert model.train_freq.frequency == 1 and model.train_freq.unit.value == "step"
    noise = model.action_noise  # OU in SB3's [-1, 1] space: sigma in units of the bound
    np.testing.assert_array_equal(noise._sigma, [0.2, 0.2])
    assert (noise._theta, noise._dt) == (0.15, 0.01)
    # Table II: tanh between the actor's hidden layers (SB3 would give ReLU), ReLU in critics
    for actor in (model.actor, model.actor_target):
        acts = [type(m) for m in actor.mu if not isinstance(m, torch.nn.Linear)]
        assert acts == [torch.nn.Tanh, torch.nn.Tanh, torch.nn.Tanh]  # the last: SB3's squash
    assert [m.out_features for m in model.actor.mu if isinstance(m, torch.nn.Linear)] == \
        [256, 256, 2]
    assert len(model.critic.q_networks) == (2 if algo == "td3" else 1)
    assert torch.nn.ReLU in {type(m) for m in model.critic.q_networks[0]}
    assert (model.policy_delay, model.target_policy_noise, model.target_noise_clip) == \
        ((2, 0.2, 0.5) if algo == "td3" else (1, 0.0, 0.0))
    model._update_learning_rate([model.actor.optimizer, model.critic.optimizer])
    assert model.actor.optimizer.param_groups[0]["lr"] == pytest.approx(1e-4)
    assert model.critic.optimizer.param_groups[0]["lr"] == pytest.approx(1e-3)
    # the played actor acts as SB3's own deterministic predict
    obs = np.stack([env.observation_space.sample() for _ in range(8)]).astype(np.float32)
    theirs, _ = model.predict(obs, deterministic=True)
    ours = _Scaled(model.actor, env.action_space.low, env.action_space.high)(torch.as_tensor(obs))
    np.testing.assert_allclose(ours.detach().numpy(), theirs, rtol=0, atol=1e-6)
    env.close()


@pytest.mark.parametrize("extra,needle", [
    ((), "'mmddpg' is not allowed.*ddpg.*td3"),
    (("env.gear_scale=1.5",), "gear_scale.*nominal physics"),
    (("env.max_episode_steps=40",), "'reacher' is not allowed: a run on its named task's own"),
])
def test_a_run_without_an_sb3_counterpart_is_refused(extra, needle):
    algo = "mmddpg" if not extra else "ddpg"
    with pytest.raises(ConfigError, match=needle):
        sb3_settings(_run_config(algo, *extra))
    # what SB3 is given is named by its hash: another setting, another reference
    assert settings_hash(sb3_settings(_run_config("ddpg"))) != \
        settings_hash(sb3_settings(_run_config("ddpg", "batch_size=32")))


def test_the_recipe_trains_resumes_and_reports_on_a_bundle(tiny_study, tmp_path):
    study = tiny_study.copy(tmp_path / "copy")
    bundle = study.bundle
    with pytest.raises(Exception, match="algos"):
        reference_runs(bundle, algos=["sac"])
    bad = run_recipe("sb3_reference.py", [f"bundle={bundle}", "algos=[td3]"], cwd=tmp_path,
                     check=False)
    assert bad.returncode == 2 and "td3" in bad.stderr  # the tiny study has no TD3 run
    args = [f"bundle={bundle}", "jobs=2"]
    out = run_recipe("sb3_reference.py", args, cwd=tmp_path).stdout
    assert "2 runs, 0 done, 2 to train" in out
    rows = pd.read_csv(bundle / CSV)
    assert sorted(set(zip(rows["algo"], rows["seed"]))) == [("ddpg", 0), ("ddpg", 1)]
    for _, g in rows.groupby("seed"):
        assert list(g["reset_seed"]) == list(range(10000, 10050))  # SPEC §6's episodes
        assert set(g["steps"]) == {150} and np.isfinite(g["discounted_cost"]).all()
    # the two seeds train differently: a seed number reaches SB3
    means = rows.groupby("seed")["discounted_cost"].mean()
    assert means[0] != means[1]
    again = run_recipe("sb3_reference.py", args, cwd=tmp_path).stdout
    assert "2 runs, 2 done, 0 to train" in again
    pd.testing.assert_frame_equal(pd.read_csv(bundle / CSV), rows)
    md = (bundle / "sb3_reference.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| reacher | ddpg | 2 |"))
    assert any(rel in row for rel in ("within seed noise", "lower (better)", "higher (worse)"))
    assert (bundle / "sb3_reference_reacher.png").stat().st_size > 0
    assert str(tmp_path) not in (bundle / "sb3_reference.json").read_text()
    # CLAIMS.md gives the same comparison beside SPEC §6's, in the summary too
    claims = markdown(check_claims(bundle, reps=200))
    nominal = claims[claims.index("## Nominal performance vs SB3 DDPG (SPEC §6)"):]
    assert "SB3 DDPG 50k" in nominal and "SB3 here, same budget and settings" in nominal
    ddpg = next(line for line in nominal.splitlines() if line.startswith("| reacher | DDPG |"))
    ref = compare_reference(reference_table(bundle)).iloc[0]  # sb3_reference.md's numbers
    assert f"diff {fmt_num(ref['diff'], 3)} [{fmt_num(ref['diff_low'], 3)}, " in ddpg
    assert f"SB3 {fmt_num(ref['sb3_mean'], 3)} ± " in ddpg and "(n=2)" in ddpg
    assert "| nominal reacher ddpg | our DDPG's cost no worse than SB3's" in claims
    # the invocation that trained them is on record; the one that trained nothing adds none
    history = read_provenance(bundle)["invocations"]
    assert len(history) == 1 and history[0]["command"].endswith("jobs=2")
    assert history[0]["trained"] == ["reacher/ddpg/seed0", "reacher/ddpg/seed1"]
    # a reference trained with other settings than its run's is refused, not compared
    rows.assign(settings="0" * 12).to_csv(bundle / CSV, index=False)
    stale = run_recipe("sb3_reference.py", args, cwd=tmp_path, check=False)
    assert stale.returncode == 2 and "trained with other settings" in stale.stderr


def test_the_comparison_is_a_welch_interval_over_seeds():
    t = pd.DataFrame({"env": "reacher", "algo": "ddpg", "seed": range(5),
                      "ours": [5.0, 5.2, 4.8, 5.1, 4.9], "sb3": [6.0, 6.1, 5.9, 6.2, 5.8]})
    r = compare_reference(t).iloc[0]
    assert r["diff"] == pytest.approx(-1.0) and r["diff_high"] < 0
    assert r["relation"] == "lower (better)"
    # every seed alike on both sides (a solved task): the difference is exact
    same = t.assign(ours=3.0, sb3=3.0)
    r = compare_reference(same).iloc[0]
    assert (r["diff"], r["diff_low"], r["diff_high"], r["relation"]) == \
        (0.0, 0.0, 0.0, "within seed noise")


def test_a_single_seed_row_says_it_has_no_interval():
    t = pd.DataFrame({"env": ["hopper"] * 3, "algo": ["ddpg", "ddpg", "td3"], "seed": [0, 1, 0],
                      "ours": [-196.0, -138.0, -170.0], "sb3": [-170.0, -150.0, -160.0]})
    rows = {line.split("|")[2].strip(): line for line in reference_markdown(t).splitlines()
            if line.startswith("| hopper")}
    assert "nan" not in rows["td3"] and "one seed: no interval" in rows["td3"]
    assert "-170.00 | -160.00 |" in rows["td3"]
    assert "±" in rows["ddpg"] and "one seed" not in rows["ddpg"]
    # CLAIMS.md's cell for it says the same, without a spread it does not have
    from mmddpg_rl.claims.evidence import SameBudget
    from mmddpg_rl.claims.render import _here_cells

    cells = _here_cells(SameBudget(1, (-170.0, np.nan), (-160.0, np.nan), None, "",
                                   "one seed: no interval"))
    assert cells == ["ours -170.000, SB3 -160.000 (n=1)", "one seed: no interval"]


def test_two_invocations_append_under_the_bundles_lock(tmp_path):
    """Two pieces of a sitting may run the recipe on one bundle: a finished run's rows are
    merged into the file under the bundle's lock, so neither writes back a stale file."""
    import threading

    from mmddpg_rl.bundle_write import bundle_lock
    from mmddpg_rl.sb3_reference import COLUMNS, _append, read_reference

    def rows(seed):
        return pd.DataFrame([["reacher", "ddpg", seed, 150, "a" * 12, "c", 0, 10000, 1.0]],
                            columns=COLUMNS)

    path = tmp_path / CSV
    _append(path, rows(0))
    with bundle_lock(tmp_path):
        other = threading.Thread(target=_append, args=(path, rows(1)))
        other.start()
        other.join(0.5)
        assert other.is_alive()  # waits for the lock
        assert list(read_reference(path)["seed"]) == [0]
    other.join(30)
    assert list(read_reference(path)["seed"]) == [0, 1]


def test_the_provenance_keeps_every_invocation(tmp_path):
    """``sb3_reference.json`` once held only the last command; such a file reads as a history
    of one, and each invocation that trains runs is appended, not written over."""
    import json

    from mmddpg_rl.bundle_format import FORMAT, MANIFEST, VERSION
    from mmddpg_rl.sb3_reference import PROVENANCE, _write_provenance

    (tmp_path / MANIFEST).write_text(json.dumps({"format": FORMAT, "version": VERSION,
                                                 "study": "s", "runs": []}))
    old = {"commit": "c0", "dirty": False, "command": "python recipes/sb3_reference.py x=1",
           "versions": {}, "study": "s"}
    (tmp_path / PROVENANCE).write_text(json.dumps(old))
    assert read_provenance(tmp_path) == {
        "study": "s", "invocations": [{k: v for k, v in old.items() if k != "study"}]}
    def this(*names):
        return {"commit": "c1", "dirty": False, "command": "c", "versions": {},
                "trained": sorted(names)}

    # each finished run rewrites its own invocation's entry (an invocation stopped midway
    # still names the runs it kept); another invocation appending meanwhile keeps its slot
    first = _write_provenance(tmp_path, this("r/ddpg/seed1"))
    second = _write_provenance(tmp_path, this("r/td3/seed0"))
    assert _write_provenance(tmp_path, this("r/ddpg/seed1", "r/ddpg/seed2"), first) == first
    assert _write_provenance(tmp_path, this("r/td3/seed0", "r/ddpg/seed0"), second) == second
    info = read_provenance(tmp_path)
    assert [i["commit"] for i in info["invocations"]] == ["c0", "c1", "c1"]
    assert [i.get("trained") for i in info["invocations"]] == [
        None, ["r/ddpg/seed1", "r/ddpg/seed2"], ["r/ddpg/seed0", "r/td3/seed0"]]
    assert read_provenance(tmp_path / "nothing") == {"study": None, "invocations": []}
