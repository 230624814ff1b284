"""The claims of the study on RARL's own tasks (issue 31): does MMDDPG help where
adversarial training is known to help? Fixed, as code and words, before that study's
numbers exist; decided by the same rule (:mod:`.rule`) and statistics as the paper's.

- **R1** (per task): under RARL's test conditions, the mass × friction grid
  (``mass_friction``: every body's mass and every geom's sliding friction scaled from
  training), MMDDPG's mean cost over the grid is lower than RARL's and than DDPG's.
- **R2** (per task): against the worst-case attack (the strongest of the trained attacker's
  seeds and the task's state-feedback family, at the task's attack bounds), MMDDPG's cost
  rises less than RARL's and than DDPG's.
- **R3** (per task): MMDDPG's robustness costs nothing nominally: its nominal cost (the
  gear × damping grid's nominal cell, no force) is not higher than DDPG's beyond seed
  noise. One-sided, as the nominal check against SB3 is: it is contradicted only when the
  CI of the difference (MMDDPG − DDPG) lies above 0; within seed noise, or lower, it holds.
- **R4**: the paper's C4 on these tasks: MMDDPG's adversary neither runs away (final
  saturation below ``RUNAWAY_SATURATION``) nor collapses (final force norm above
  ``COLLAPSE_NORM`` of its largest value).
- **P** (per task): RARL's own claim (Pinto et al. 2017), in the DDPG form trained here:
  RARL's mean cost over the mass × friction grid is lower than DDPG's and than TD3's.

Every claim is a conjunction ("lower than RARL's *and* DDPG's"): a statement whose
algorithms are not both in the bundle is left out, and the claim can then not hold on the
others (:class:`~.rule.Claim`'s ``lacking``): it is contradicted by one of them, or else not
evaluated. R2 needs the worst case of all three algorithms, at the bounds at which all three
were attacked (the study attacks them at the attack scan's two bounds, docs/rarl_study.md),
one set of bounds for both its statements.

Costs are the project's (SPEC §1): discounted (γ = 0.99) sums of −reward, so on these tasks,
whose rewards are mostly positive, they are negative and lower is still better; a rise is
over the nominal cost's magnitude (docs/attack.md). RARL's paper reported undiscounted
returns over whole episodes: P tests its claim in this project's measure, which weighs an
episode's first few hundred steps most.
"""

from __future__ import annotations

from .. import report
from .evidence import Evidence
from .paper import QUOTES as PAPER_QUOTES, settle, claim_c4, lower_cost, lower_rise
from .rule import CONTRADICTED, HOLDS, UNRESOLVED, Claim, Statement, decided, \
    has_enough_seeds, possible_below
from .statistics import grid_mean

#: RARL's tasks (Pinto et al. 2017) that this claim set is judged on, where bundled
TASKS = ("hopper", "halfcheetah", "walker2d", "swimmer", "invertedpendulum")
#: RARL's test conditions
PROTOCOL = "mass_friction"

QUOTES = {
    "R1": "(issue 31, not the paper) Where adversarial training is known to help, MMDDPG "
          "should help too: under RARL's test conditions (mass and friction changed from "
          "training) its cost should be lower than RARL's and DDPG's.",
    "R2": "(issue 31) Against the worst force attacker the project can find for each frozen "
          "policy, MMDDPG's cost should rise less than RARL's and DDPG's.",
    "R3": "(issue 31) The robustness should be bought at no nominal price: MMDDPG's nominal "
          "cost no worse than DDPG's beyond seed noise.",
    "R4": PAPER_QUOTES["C4"],
    "P": "(Pinto et al. 2017, RARL, paraphrased) Policies trained against an adversary that "
         "pushes named bodies are more robust to test conditions that differ from training "
         "(mass and friction) than policies trained without one. Their baseline was TRPO; "
         "here RARL is in its DDPG form and the baselines are DDPG (its own learner: the "
         "like-for-like test) and TD3, in this project's discounted cost, not their "
         "undiscounted return.",
    "SB3": "(issue 31) Reference: Stable-Baselines3's DDPG and TD3 at the same budget and "
           "settings, run here as `results/calibration` does (the same episodes, within seed "
           "noise).",
}


def task_envs(ev: Evidence) -> list[str]:
    """The bundle's envs this claim set judges: RARL's tasks, in the bundle's order."""
    return [env for env in ev.study.envs if env in TASKS]


def _pairwise(ev: Evidence, key: str, title: str, env: str, protocol: str,
              pairs, statement) -> Claim:
    """A claim of ``statement(a, b)`` for each pair whose algorithms ``protocol`` has; the
    others are what it lacks."""
    claim = Claim(key, title, QUOTES[key.split()[0]])
    for a, b in pairs:
        missing = [x for x in (a, b) if not ev.has(env, protocol, x)]
        if missing:
            claim.lacking.append(f"{report.algo_label(a)} vs {report.algo_label(b)}: not in "
                                 f"the bundle for {env} {protocol}: "
                                 + ", ".join(map(report.algo_label, missing)))
            continue
        claim.statements.append(statement(a, b))
        seeds = min(ev.matrix(env, protocol, x).shape[0] for x in (a, b))
        claim.seeds = seeds if not claim.seeds else min(claim.seeds, seeds)
    if not claim.statements:
        claim.missing = f"{env}: none of the compared algorithms' {protocol} results is bundled"
    return claim


def claim_r1(ev: Evidence, env: str) -> Claim:
    return _pairwise(ev, f"R1 {env}", f"{env}, mass × friction grid: MMDDPG's cost lower than "
                     "RARL's and DDPG's", env, PROTOCOL,
                     [("mmddpg", "rarl"), ("mmddpg", "ddpg")],
                     lambda a, b: lower_cost(ev, env, PROTOCOL, a, b))


def claim_p(ev: Evidence, env: str) -> Claim:
    return _pairwise(ev, f"P {env}", f"{env}, mass × friction grid (RARL's claim): RARL's cost "
                     "lower than DDPG's and TD3's", env, PROTOCOL,
                     [("rarl", "ddpg"), ("rarl", "td3")],
                     lambda a, b: lower_cost(ev, env, PROTOCOL, a, b))


R2_ALGOS = ("mmddpg", "rarl", "ddpg")


def claim_r2(ev: Evidence, env: str) -> Claim:
    claim = Claim(f"R2 {env}", f"{env}, worst-case attack: MMDDPG's cost rises less than "
                  "RARL's and DDPG's", QUOTES["R2"])
    why = {x: ("not attacked" if not ev.attack_bounds(env, x) else
               "attacked without the worst case (recipes/worst_case.py adds it)")
           for x in R2_ALGOS if not (ev.attack_bounds(env, x) and ev.has_worst(env, x))}
    if "mmddpg" in why:
        claim.missing = f"{env}: MMDDPG {why['mmddpg']}"
        return claim
    judged = [x for x in R2_ALGOS if x not in why]
    bounds = sorted(set.intersection(*(set(ev.attack_bounds(env, x)) for x in judged)))
    if not bounds:
        claim.missing = (f"{env}: no bound at which " + " and ".join(
            map(report.algo_label, judged)) + " were all attacked")
        return claim
    claim.lacking += [f"{report.algo_label(x)}: {w}" for x, w in why.items()]
    for x in judged:
        if left := sorted(set(ev.attack_bounds(env, x, complete=False)) - set(bounds)):
            claim.notes.append(f"{report.algo_label(x)}'s bounds " + ", ".join(
                f"{b:g} N" for b in left) + " are not judged: not every compared algorithm, "
                "or not every seed of one, was attacked there")
    for b in judged[1:]:
        claim.statements.append(lower_rise(ev, env, "mmddpg", b, bounds, "worst"))
    claim.seeds = min(ev.attack_rise(env, x, bounds, "worst").shape[0] for x in judged)
    return claim


#: R3's one-sided reading of "is the nominal cost lower": a cost within seed noise of
#: DDPG's, or lower, is no worse; only a CI wholly above 0 says it is worse
_NO_WORSE = {HOLDS: HOLDS, UNRESOLVED: HOLDS, CONTRADICTED: CONTRADICTED}


def claim_r3(ev: Evidence, env: str) -> Claim:
    claim = Claim(f"R3 {env}", f"{env}, nominal: MMDDPG's cost no worse than DDPG's beyond "
                  "seed noise", QUOTES["R3"])
    if not (ev.has(env, "mismatch", "mmddpg") and ev.has(env, "mismatch", "ddpg")):
        claim.missing = f"{env}: the nominal (gear × damping) results of MMDDPG and DDPG"
        return claim
    a, b = ev.nominal(env, "mmddpg")[:, None], ev.nominal(env, "ddpg")[:, None]

    def compute(boot):
        d = boot.diff(grid_mean, a, b, "nominal", env, "mmddpg", "ddpg")
        return d, frozenset(_NO_WORSE[v] for v in possible_below(d, 0.0)), None

    d, possible, _ = settle(ev, compute)
    if not has_enough_seeds(a, b):
        possible = frozenset({UNRESOLVED})
    claim.statements.append(Statement(
        f"MMDDPG's nominal cost is not higher than DDPG's beyond seed noise ({env})",
        "difference of nominal means; one-sided (within seed noise counts as no worse)",
        [("nominal MMDDPG − DDPG", d)], decided(possible), possible=possible))
    claim.seeds = min(len(a), len(b))
    return claim


def claim_r4(ev: Evidence, bundle) -> Claim:
    """C4's statements on the bundle's RARL tasks, under R4's name."""
    c = claim_c4(ev, bundle, task_envs(ev))
    c.key, c.quote = "R4", QUOTES["R4"]
    c.title = ("RARL's tasks: " + c.title)
    return c


def rarl_task_claims(ev: Evidence, bundle) -> list[Claim]:
    """R1–R3 and P per task, then R4, for the bundle's RARL tasks."""
    out = []
    for env in task_envs(ev):
        out += [claim_r1(ev, env), claim_r2(ev, env), claim_r3(ev, env), claim_p(ev, env)]
    if out:
        out.append(claim_r4(ev, bundle))
    return out
