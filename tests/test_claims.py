"""The claims check on small synthetic bundles whose verdicts are known by construction."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pandas as pd
import pytest

from conftest import run_recipe
from mmddpg_rl import bundle as bd
from mmddpg_rl import claims
from mmddpg_rl.envs import task_spec
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.evaluation import protocol_grid

ALGOS = ("mmddpg", "ddpg", "rarl", "pr_ddpg", "nr_ddpg")
SEEDS = 8
REPS = 200


def write_bundle(root, cost, adversary=(0.1, 0.3), seeds=SEEDS, rise=None,
                 episodes=(("disturbance", 2), ("mismatch", 2)), spread=0.0,
                 envs=("reacher", "pusher"), algos=ALGOS, worst=False):
    """A bundle in the real layout. ``cost(env, algo, seed, load, rng) -> mean cost`` where
    ``load`` in [0, 1] is how hard the configuration is; ``adversary`` is MMDDPG's final
    (saturation, force norm as a fraction of its largest); ``rise(env, algo, seed, bound,
    rng)``, when given, the attacker's rise over the nominal cost in an ``attack.parquet``
    (the first env only, so Pusher's attack claim has no data); ``seeds``: a number, or one per
    algorithm. Episode ``e`` of every configuration and protocol has reset seed ``100 + e``
    (common random numbers, as the evaluation draws them) and costs ``spread * e`` more than
    the configuration's cost, as an episode's target position moves a Reacher cost;
    ``worst``: the attack tables carry the worst case too (the attacker's rise + 0.05, from
    a family member that pushes harder)."""
    rng = np.random.default_rng(0)
    for env in envs:
        for algo in algos:
            for seed in range(seeds[algo] if isinstance(seeds, dict) else seeds):
                d = bd.run_dir(root, env, algo, seed)
                d.mkdir(parents=True)
                for protocol, n in episodes:
                    grid = pd.DataFrame(protocol_grid(env, protocol))
                    load = np.linspace(0, 1, len(grid))
                    if protocol == "mismatch":  # the nominal cell is the easiest
                        nominal = (grid["gear_scale"] == 1) & (grid["damping_scale"] == 1)
                        load = np.where(nominal, 0.0, np.maximum(load, 0.05))
                    ep = pd.concat([grid.assign(config=np.arange(len(grid)), episode=e,
                                                reset_seed=100 + e) for e in range(n)])
                    ep["discounted_cost"] = (np.tile([cost(env, algo, seed, x, rng)
                                                      for x in load], n)
                                             + spread * ep["episode"])
                    ep.to_parquet(d / f"{protocol}_episodes.parquet", index=False)
                    grid["mean_cost"] = ep.groupby("config")["discounted_cost"].mean().to_numpy()
                    grid["std_cost"], grid["episodes"] = 1.0, n
                    grid.to_parquet(d / f"{protocol}.parquet", index=False)
                steps = np.arange(1, 101) * 1000
                sat, norm = adversary if algo == "mmddpg" else (0.9, 0.8)
                spec = task_spec(env)
                largest = spec.force_bound * np.sqrt(spec.force_dim)
                m = pd.concat([pd.DataFrame({"key": k, "step": steps, "timestamp": steps,
                                             "value": np.full(100, v)})
                               for k, v in (("train/adversary_saturation", sat),
                                            ("train/adversary_norm", norm * largest),
                                            ("train/episode_discounted_cost", 1.0))])
                m.to_parquet(d / "metrics.parquet", index=False)
                if rise is not None and env == envs[0]:
                    rows = []
                    for bound in (1.0, 5.0):
                        nominal = cost(env, algo, seed, 0.0, rng)
                        r = {"nominal": 0.0, "random": 0.01,
                             "attacker": rise(env, algo, seed, bound, rng)}
                        if worst:
                            r["against_velocity"] = r["worst"] = r["attacker"] + 0.05
                        rows += [{"bound": bound, "condition": c,
                                  "mean": nominal + abs(nominal) * x,
                                  "std": 1.0, "std_attacker_seeds": 0.1, "rise": x}
                                 for c, x in r.items()]
                    pd.DataFrame(rows).to_parquet(d / "attack.parquet", index=False)
                info = {"env": env, "algo": algo, "seed": seed, "run_id": f"{env}{algo}{seed}",
                        "experiment": "x", "status": "FINISHED", "start_time": 0,
                        "end_time": 1, "commit": "0" * 40,
                        "tags": {"study": "syn", "eval_episodes": "2"},
                        "params": {"total_steps": "1000"}, "config": {},
                        "counters": {"step": 1000}}
                (d / "run.json").write_text(json.dumps(info))
    bd.write_manifest(root, "syn")
    return root


def verdicts(root):
    res = claims.check_claims(root, reps=REPS)
    return {c.key: c.verdict for c in res.claims}, res


def test_clearly_better_holds(tmp_path):
    def cost(env, algo, seed, load, rng):
        if algo == "mmddpg":
            return 10 + 0.5 * load + rng.normal(0, 0.05)
        if (env, algo) == ("reacher", "rarl"):  # C1: RARL is good on Reacher too
            return 12 + 1.0 * load + rng.normal(0, 0.05)
        return 20 + 8 * load + rng.normal(0, 2.0)

    got, res = verdicts(write_bundle(tmp_path / "b", cost))
    assert got == {"C1": "holds", "C2": "holds", "C3 reacher": "holds", "C3 pusher": "holds",
                   "C4": "holds", "A": "not evaluated"}, got
    md = claims.markdown(res)
    assert claims.QUOTES["C2"] in md and "## Verdict rule" in md
    (c1,) = [c for c in res.claims if c.key == "C1"]  # the scale of the grid's effect
    (scale,) = [n for n in c1.notes if n.startswith("the reacher disturbance grid moves")]
    assert re.search(r"MMDDPG 0\.[3-7]\d* \(\d\.?\d* % of its nominal cost 10\.?\d* ± 0\.\d+ "
                     r"over seeds\), DDPG \d", scale), scale
    assert "nominal performance, not sensitivity" not in scale  # the grid moves costs
    sens = {(r["env"], r["protocol"], r["algo"]): r for r in res.sensitivity}
    r = sens[("reacher", "disturbance", "ddpg")]
    assert r["sensitivity"].low > 1 and not r["flat"]  # 8 × mean load ≈ 4 above nominal
    # SB3 DDPG's 50k cost (SPEC §6) is 5.12 on Reacher, 28.8 on Pusher; this DDPG costs ~20
    ref = {r["env"]: (r["reference"].verdict, r["reference"].relation)
           for r in res.nominal if r.get("reference")}
    assert ref == {"reacher": ("contradicted", "higher (worse)"),
                   "pusher": ("holds", "lower (better)")}, ref


def test_sensitivity_pairs_each_episode_with_the_nominal_one(tmp_path):
    """500 force episodes against 100 nominal ones, whose costs differ by episode: only a
    paired shift recovers what the force did (an unpaired one adds the episodes' spread)."""
    def cost(env, algo, seed, load, rng):
        return 10 + seed + (2 * load if algo == "mmddpg" else 0.0)

    root = write_bundle(tmp_path / "b", cost, spread=5.0,
                        episodes=(("disturbance", 4), ("mismatch", 2)))
    res = claims.check_claims(root, reps=REPS)
    sens = {(r["env"], r["protocol"], r["algo"]): r for r in res.sensitivity}
    for env in ("reacher", "pusher"):
        ddpg, mmddpg = sens[(env, "disturbance", "ddpg")], sens[(env, "disturbance", "mmddpg")]
        assert ddpg["sensitivity"].value == ddpg["worst"].value == 0  # not +5: unmoved
        assert ddpg["sensitivity"].low == ddpg["sensitivity"].high == 0
        assert mmddpg["sensitivity"].value == pytest.approx(1.0)  # 2 × the mean load ½
        assert mmddpg["worst"].value == pytest.approx(2.0)
    (c1,) = [c for c in res.claims if c.key == "C1"]
    (s,) = [s for s in c1.statements if s.text.startswith("MMDDPG has a smaller sensitivity "
                                                          "than DDPG")]
    assert s.stats[0][1].value == pytest.approx(1.0) and s.verdict == "contradicted"


def test_a_side_with_too_few_seeds_is_not_resolved(tmp_path):
    """One or two seeds give a bootstrap with no spread: no verdict is read from them."""
    def cost(env, algo, seed, load, rng):
        return (10 if algo in ("mmddpg", "rarl") else 20) + load + rng.normal(0, 0.05)

    got, res = verdicts(write_bundle(tmp_path / "b", cost, seeds={
        **dict.fromkeys(ALGOS, SEEDS), "rarl": claims.MIN_SEEDS - 1}))
    (c1,) = [c for c in res.claims if c.key == "C1"]
    by = {s.text: s.verdict for s in c1.statements}
    assert by["MMDDPG has a lower mean cost than DDPG (reacher, disturbance)"] == "holds"
    assert by["RARL has a lower mean cost than DDPG (reacher, disturbance)"] == "not resolved"
    assert got["C1"] == f"not resolved at {claims.MIN_SEEDS - 1} seeds", got


def test_clearly_worse_is_contradicted(tmp_path):
    def cost(env, algo, seed, load, rng):
        if algo in ("mmddpg", "rarl"):
            return 30 + 8 * load + rng.normal(0, 2.0)
        return 10 + 0.5 * load + rng.normal(0, 0.05)

    got, _ = verdicts(write_bundle(tmp_path / "b", cost, adversary=(0.97, 0.9)))
    assert got.pop("A") == "not evaluated"  # no attack results in this bundle
    assert set(got.values()) == {"contradicted"}, got


def test_identical_algorithms_are_not_resolved(tmp_path):
    def cost(env, algo, seed, load, rng):  # every algorithm: the same numbers
        return 10 + 3 * load + np.random.default_rng(seed).normal(0, 1.0)

    got, _ = verdicts(write_bundle(tmp_path / "b", cost))
    for key in ("C1", "C2", "C3 reacher", "C3 pusher"):
        assert got[key] == f"not resolved at {SEEDS} seeds", got


def test_a_flat_grid_gets_no_verdict_but_its_number(tmp_path):
    def cost(env, algo, seed, load, rng):  # the force moves no cost beyond the 4th decimal
        return (10 if algo == "mmddpg" else 20) + 1e-5 * load + seed

    root = write_bundle(tmp_path / "b", cost)
    out = run_recipe("claims.py", [f"bundle={root}", f"bootstrap_reps={REPS}"],
                     cwd=tmp_path).stdout
    assert f"claims in {root / 'CLAIMS.md'}" in out
    md = (root / "CLAIMS.md").read_text()
    assert md.count("Verdict: **no verdict**") == 4  # C1, C2 and both C3: every grid is flat
    assert "reacher disturbance: across all 20 configurations no algorithm's mean cost " \
           "moves by more than 1e-05" in md
    assert "| reacher | disturbance | MMDDPG |" in md and "no (range < 0.001)" in md


def test_a_grid_that_moves_costs_less_than_the_seeds_differ_says_so(tmp_path):
    """Above FLAT_TOL the verdicts stand, but a grid whose effect is far below the seeds'
    spread of nominal cost is named as measuring that spread (Reacher's force grid)."""
    def cost(env, algo, seed, load, rng):
        return (10 if algo == "mmddpg" else 20) + 0.01 * load + seed

    _, res = verdicts(write_bundle(tmp_path / "b", cost))
    (c1,) = [c for c in res.claims if c.key == "C1"]
    (scale,) = [n for n in c1.notes if n.startswith("the reacher disturbance grid moves")]
    assert "MMDDPG 0.01 (" in scale and scale.endswith(
        "differences between the seeds' nominal performance, not sensitivity to the grid"), scale
    assert c1.verdict != claims.NO_VERDICT  # a note, not a change of the rule


def test_attack_claim_from_the_rises(tmp_path):
    """MMDDPG's rise under the attacker against every baseline's, per env; an env without
    attack results is marked not evaluated, and so is the claim of a bundle without any."""
    def cost(env, algo, seed, load, rng):
        return 10 + load + rng.normal(0, 0.1)

    def rise(env, algo, seed, bound, rng):  # MMDDPG rises least; the others 3x as much
        return (0.02 if algo == "mmddpg" else 0.06) * bound + rng.normal(0, 0.005)

    got, res = verdicts(write_bundle(tmp_path / "b", cost, rise=rise))
    assert got["A reacher"] == "holds" and got["A pusher"] == "not evaluated", got
    (a,) = [c for c in res.claims if c.key == "A reacher"]
    assert [s.text for s in a.statements] == [
        f"MMDDPG's cost rises less than {b}'s under a trained attacker (reacher, bounds 1 N, "
        "5 N)" for b in ("DDPG", "RARL", "PR-DDPG", "NR-DDPG")]
    assert a.seeds == SEEDS and any(re.fullmatch(r"MMDDPG: mean rise under the attacker "
                                                 r"\+[12]\.\d % at 1 N, \+\d+\.\d % at 5 N", n)
                                    for n in a.notes), a.notes
    md = claims.markdown(res)
    assert "| A reacher |" in md and "**Not evaluated:** pusher: needs the attack" in md

    got, _ = verdicts(write_bundle(tmp_path / "worse", cost, rise=lambda e, al, s, b, r:
                                   (0.2 if al == "mmddpg" else 0.02) * b + r.normal(0, 0.005)))
    assert got["A reacher"] == "contradicted", got


def test_an_unresolved_comparison_says_which_way_it_leans(tmp_path):
    """MMDDPG rises less than every baseline on 7 of 8 seeds but one seed rises 50 times as
    much: P(lower)'s CI lies above ½, the difference's spans 0. The rule leaves it not
    resolved; the table says it leans holds, and the summary counts it."""
    def cost(env, algo, seed, load, rng):
        return 10 + load + rng.normal(0, 0.1)

    def rise(env, algo, seed, bound, rng):
        if algo == "mmddpg":
            return 1.0 if seed == SEEDS - 1 else 0.01 * bound
        return 0.03 * bound + rng.normal(0, 0.002)

    got, res = verdicts(write_bundle(tmp_path / "b", cost, rise=rise))
    assert got["A reacher"] == f"not resolved at {SEEDS} seeds", got
    (a,) = [c for c in res.claims if c.key == "A reacher"]
    assert {s.verdict for s in a.statements} == {claims.UNRESOLVED}
    assert {s.lean for s in a.statements} == {
        "leans holds: only the CI of P(lower) is past its threshold"}, a.statements
    md = claims.markdown(res)
    assert "| not resolved (leans holds: only the CI of P(lower) is past its threshold) |" in md
    assert "| 0 / 0 / 4 / 0; 4 leans holds |" in md and "**Leaning**" in md
    assert claims.lean(claims.HOLDS, claims.HOLDS) is None
    assert claims.lean(claims.HOLDS, claims.CONTRADICTED) == "the two CIs point opposite ways"


def test_ddpg_meets_sb3_on_its_own_episodes_when_the_bundle_has_them(tmp_path):
    """With every DDPG seed's calibration episodes (SPEC §6's), the SB3 comparison uses
    them instead of the nominal cell; with one seed's missing it falls back, and says so."""
    def cost(env, algo, seed, load, rng):
        return 20 + load + rng.normal(0, 0.1)  # far above SB3's 5.12 on Reacher

    root = write_bundle(tmp_path / "b", cost, algos=("mmddpg", "ddpg"))
    study, boot = bd.load_bundle(root), claims.Bootstrap(REPS, 0, 0.95)

    def ddpg_reference(env):
        # the nominal rows alone, on the study loaded once: the calibration files are read
        # anew by each Evidence (check_claims would load the whole bundle again)
        (row,) = [r["reference"] for r in claims.nominal_rows(claims.Evidence(study, boot, root))
                  if r["env"] == env and r.get("reference")]
        return row

    assert ddpg_reference("reacher").verdict == claims.CONTRADICTED
    for seed in range(SEEDS):  # on SB3's episodes this DDPG costs what SB3's does
        pd.DataFrame({"episode": range(50), "reset_seed": range(10_000, 10_050),
                      "discounted_cost": 5.0 + 0.01 * seed}).to_parquet(
            bd.run_dir(root, "reacher", "ddpg", seed) / bd.CALIBRATION, index=False)
    ref = ddpg_reference("reacher")
    assert (ref.verdict, ref.on) == (claims.HOLDS, "SB3's episodes")
    assert ref.ours.value == pytest.approx(5.0 + 0.01 * (SEEDS - 1) / 2)
    assert ddpg_reference("pusher").on == "the nominal cell's episodes, not SB3's"
    assert "ours on SB3's episodes 5.03" in claims.markdown(claims.claims_of(study, root, boot))
    (bd.run_dir(root, "reacher", "ddpg", 0) / bd.CALIBRATION).unlink()
    assert ddpg_reference("reacher").verdict == claims.CONTRADICTED


def test_notebook_opens_a_bundle_with_its_claims(tmp_path, monkeypatch):
    """``MMDDPG_BUNDLE`` points the study notebook at a bundle: its report, figures and the
    claims check, with no MLflow store."""
    import nbformat
    from nbclient import NotebookClient

    from conftest import ROOT

    root = write_bundle(tmp_path / "b", lambda env, algo, seed, load, rng:
                        10 + load + rng.normal(0, 0.1), algos=("mmddpg", "ddpg", "rarl"))
    for name in ("MMDDPG_TRACKING_URI", "MMDDPG_STUDY"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("MMDDPG_BUNDLE", str(root))
    monkeypatch.setenv("MMDDPG_BOOTSTRAP_REPS", str(REPS))
    monkeypatch.setenv("MMDDPG_REPORT_DIR", str(tmp_path / "nb"))
    monkeypatch.setenv("RL_WARNINGS", "0")
    nb = nbformat.read(ROOT / "notebooks" / "study_report.ipynb", as_version=4)
    NotebookClient(nb, kernel_name="python3", timeout=300,
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    printed = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert f"bundle {root}," in printed, printed
    text = "".join(str(o.get("data", {}).get("text/markdown", "")) for o in outputs)
    assert "# The paper's claims, checked: study `syn`" in text and "| C4 |" in text
    assert any("image/png" in o.get("data", {}) for o in outputs)
    assert (tmp_path / "nb" / "results.md").exists()


def test_bad_input_is_a_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="bundle="):
        claims.check_claims(tmp_path)
    with pytest.raises(ConfigError, match="bootstrap_reps=0"):
        claims.check_claims(tmp_path, reps=0)
    root = write_bundle(tmp_path / "b", lambda *a: 10.0, seeds=3)
    (bd.run_dir(root, "pusher", "ddpg", 1) / "disturbance_episodes.parquet").unlink()
    with pytest.raises(ConfigError, match=r"lacks the per-episode costs of pusher disturbance "
                       r"or of its nominal mismatch cell for DDPG seeds \[1\]"):
        claims.check_claims(root, reps=REPS)


def test_a_bound_within_its_monte_carlo_error_of_the_threshold_decides_nothing():
    """A CI bound is itself an estimate: one that its Monte Carlo error could carry past the
    threshold leaves the statement at the threshold, whatever side it fell on this time."""
    replicates = np.arange(20_000, dtype=np.float64)
    # the 2.5 % quantile's rank moves by sqrt(B q (1 - q)) = 22 between draws of B replicates
    assert claims.mc_error(replicates, 0.025) == pytest.approx(22.5, abs=1)
    assert claims.mc_error(np.full(100, 0.5), 0.025) == 0.0
    near = claims.Stat(-0.3, -0.5, -0.001, 0.002, 0.002)
    assert claims.below(near, 0.0) == claims.AT_THRESHOLD
    assert claims.possible_below(near, 0.0) == {claims.HOLDS, claims.UNRESOLVED}
    assert claims.below(claims.Stat(-0.3, -0.5, -0.001, 1e-5, 1e-5), 0.0) == claims.HOLDS
    assert claims.below(claims.Stat(0.3, 0.001, 0.5, 1e-3, 1e-3), 0.0) == claims.AT_THRESHOLD
    assert claims.below(claims.Stat(0.0, -0.1, 0.1, 0.01, 0.01), 0.0) == claims.UNRESOLVED
    # a claim is at the threshold when its verdict depends on such a statement
    h, u, c = ({claims.HOLDS}, {claims.UNRESOLVED}, {claims.CONTRADICTED})
    at = {claims.HOLDS, claims.UNRESOLVED}
    assert claims.combine_possible([frozenset(h), frozenset(at)]) == at
    assert claims.combine_possible([frozenset(c), frozenset(at)]) == c
    assert claims.combine_possible([frozenset(u), frozenset(at)]) == u


@pytest.mark.slow  # three bootstraps of the paper's bundle at the published 20,000 replicates
def test_the_published_marks_do_not_depend_on_the_bootstrap_seed(paper_claims):
    """Issue 32: over 30 bootstrap seeds at 2,000 replicates, some of results/paper's marks
    flipped. Now every statement's verdict and lean and every claim's verdict are the same
    under three bootstrap seeds, and CLAIMS.md prints the Monte Carlo errors. Seed 0's are
    the published ones (conftest.paper_claims, checked once for the test run)."""
    from conftest import ROOT

    root = ROOT / "results" / "paper"
    study = bd.load_bundle(root)
    results = [paper_claims] + [
        claims.claims_of(study, root, claims.Bootstrap(claims.DEFAULT_REPS, seed, 0.95))
        for seed in (1, 2)]
    marks = [{c.key: (c.verdict, [(s.text, s.verdict, s.lean) for s in c.statements])
              for c in res.claims} for res in results]
    assert marks[1] == marks[0] and marks[2] == marks[0]
    md = claims.markdown(results[0])
    assert "Monte Carlo error of the CI bounds" in md and "| MC error |" in md


def test_the_rarl_task_claims_on_a_synthetic_hopper_bundle(tmp_path):
    """Issue 31's claims, fixed before its study: on a bundle of RARL's Hopper, R1 (mass ×
    friction: MMDDPG below RARL and DDPG), R2 (attack rise below both), P (RARL below DDPG
    and TD3) hold by construction and R3 (MMDDPG's nominal cost no worse than DDPG's) is
    contradicted: MMDDPG's nominal cell costs more, while its grid mean is lower; R4 is C4
    on Hopper. No paper claim is judged on it, and CLAIMS.md says which set it checks."""
    def cost(env, algo, seed, load, rng):
        # grid means (load 0 to 1): MMDDPG 2.25, RARL 3.0, DDPG 3.5, TD3 3.75; nominal
        # (load 0): MMDDPG 2.0 above DDPG's and TD3's 1.0
        base, slope = {"mmddpg": (2.0, 0.5), "rarl": (2.5, 1.0), "ddpg": (1.0, 5.0),
                       "td3": (1.0, 5.5)}[algo]
        return base + slope * load + rng.normal(0, 0.02)

    def rise(env, algo, seed, bound, rng):
        return (0.1 if algo == "mmddpg" else 0.6) * bound + rng.normal(0, 0.01)

    algos = ("mmddpg", "rarl", "ddpg", "td3")
    grids = (("mismatch", 2), ("mass_friction", 2))
    expected = {"R1 hopper": "holds", "R2 hopper": "holds", "R3 hopper": "contradicted",
                "P hopper": "holds", "R4": "holds"}
    root = write_bundle(tmp_path / "b", cost, rise=rise, envs=("hopper",), algos=algos,
                        seeds=5, episodes=grids, worst=True)
    got, res = verdicts(root)
    assert got == expected, got
    md = claims.markdown(res)
    assert md.startswith("# MMDDPG on RARL's tasks: the claims, checked")
    assert claims.rarl_tasks.QUOTES["P"] in md and "## Verdict rule" in md
    (r2,) = [c for c in res.claims if c.key == "R2 hopper"]
    assert "worst case" in r2.statements[0].text and "1 N, 5 N" in r2.statements[0].text

    # the tasks' costs are negative (cost = −reward): the same bundle 10 lower in every
    # cost, and so with the attacks' rises over |nominal|, gets the same verdicts
    def negative(env, algo, seed, load, rng):
        return cost(env, algo, seed, load, rng) - 10.0

    got, _ = verdicts(write_bundle(tmp_path / "neg", negative, rise=rise, envs=("hopper",),
                                   algos=algos, seeds=5, episodes=grids, worst=True))
    assert got == expected, got

    # a bound one seed lacks (an attack job that failed) is left out of R2, and said so
    holed = shutil.copytree(tmp_path / "b", tmp_path / "holed")
    table = bd.run_dir(holed, "hopper", "rarl", 3) / "attack.parquet"
    full = pd.read_parquet(table)
    full[full["bound"] == 1.0].to_parquet(table, index=False)
    bd.write_manifest(holed, "syn")
    got, res = verdicts(holed)
    assert got == expected, got
    (r2,) = [c for c in res.claims if c.key == "R2 hopper"]
    assert all("bounds 1 N)" in s.text for s in r2.statements), r2.statements
    assert any("5 N are not judged" in n and "every seed" in n for n in r2.notes), r2.notes

    # R2 is judged on the worst case only: attack tables without it leave it not evaluated
    got, _ = verdicts(write_bundle(tmp_path / "nw", cost, rise=rise, envs=("hopper",),
                                   algos=algos, seeds=5, episodes=grids))
    assert got["R2 hopper"] == "not evaluated", got

    # a conjunction does not hold on the half that is bundled: without RARL, R1 and R2 are
    # not evaluated though MMDDPG beats DDPG, and P compares nothing ...
    partial = ("mmddpg", "ddpg", "td3")
    got, res = verdicts(write_bundle(tmp_path / "p", cost, rise=rise, envs=("hopper",),
                                     algos=partial, seeds=5, episodes=grids, worst=True))
    assert got == {"R1 hopper": "not evaluated", "R2 hopper": "not evaluated",
                   "R3 hopper": "contradicted", "P hopper": "not evaluated", "R4": "holds"}, got
    by_key = {c.key: c for c in res.claims}
    assert [s.verdict for s in by_key["R1 hopper"].statements] == ["holds"]
    assert "**Incomplete:** MMDDPG vs RARL" in claims.markdown(res)

    # ... but a statement that is bundled and contradicted still contradicts it
    def mmddpg_worse(env, algo, seed, load, rng):
        return cost(env, algo, seed, load, rng) + (5.0 if algo == "mmddpg" else 0.0)

    got, _ = verdicts(write_bundle(tmp_path / "pc", mmddpg_worse, envs=("hopper",),
                                   algos=partial, seeds=5, episodes=grids))
    assert got["R1 hopper"] == "contradicted", got

    # within seed noise counts as no worse (one-sided), and two seeds decide nothing
    def same_nominal(env, algo, seed, load, rng):
        return cost(env, algo, seed, load, rng) - (1.0 if algo == "mmddpg" else 0.0)

    got, _ = verdicts(write_bundle(tmp_path / "c", same_nominal, envs=("hopper",),
                                   algos=algos, seeds=5,
                                   episodes=(("mismatch", 2), ("mass_friction", 2))))
    assert got["R3 hopper"] == "holds" and got["R2 hopper"] == "not evaluated", got
    got, _ = verdicts(write_bundle(tmp_path / "d", cost, envs=("hopper",), algos=algos,
                                   seeds=2, episodes=(("mismatch", 2), ("mass_friction", 2))))
    assert got["R1 hopper"].startswith("not resolved") and got["R3 hopper"].startswith(
        "not resolved"), got

    # a bundle with a paper task and a RARL task: each claim set judges its own tasks only
    got, res = verdicts(write_bundle(tmp_path / "e", cost, envs=("reacher", "hopper"),
                                     algos=algos, seeds=5,
                                     episodes=(("mismatch", 2), ("mass_friction", 2))))
    assert {"C4", "R4", "R1 hopper", "P hopper"} <= set(got) and "R1 reacher" not in got
    by_key = {c.key: c for c in res.claims}
    assert by_key["C4"].statements and all("(reacher)" in s.text
                                           for s in by_key["C4"].statements)
    assert by_key["R4"].statements and all("(hopper)" in s.text
                                           for s in by_key["R4"].statements)
    assert claims.markdown(res).startswith("# The paper's claims, checked")
