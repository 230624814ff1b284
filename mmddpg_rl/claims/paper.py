"""The claims themselves: the paper's (C1–C4) and ours (the worst-case attack, our DDPG
against SB3's), each quoted and split into statements that the rule (:mod:`.rule`) decides
from the evidence (:mod:`.evidence`)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Optional

from .. import report
from .evidence import FINAL_PHASE, Evidence, adversary_end_state
from .rule import (AT_THRESHOLD_LEAN, CONTRADICTED, HOLDS, UNRESOLVED, Claim, Statement,
                   decided, has_enough_seeds, lean, possible_below)
from .statistics import (REFINE, Bootstrap, Stat, cell_spread, error_bar,
                         grid_mean, worst_cell)

#: saturation (fraction of outputs within 1 % of the bound) above which it ran away
RUNAWAY_SATURATION = 0.5
#: mean force norm, as a fraction of its largest possible value, below which it collapsed
COLLAPSE_NORM = 0.01
BASELINES = ("ddpg", "rarl", "pr_ddpg", "nr_ddpg")


QUOTES = {
    "C1": "In the Reacher environment, both MMDDPG and RARL exhibit competitive performance by "
          "achieving low average costs with minimal variance. [...] However, DDPG and "
          "action-robust variants (PR-DDPG and NR-DDPG) show higher sensitivity to "
          "disturbances, as evidenced by their larger error bars.",
    "C2": "As task complexity and the temporal horizon increase, RARL suffers from higher "
          "average costs and significantly larger variances. [...] In contrast, MMDDPG "
          "consistently achieves the lowest average cost and variance in Pusher. [...] "
          "Action-robust methods, such as PR-DDPG and NR-DDPG, perform notably worse, "
          "particularly in the Pusher task.",
    "C3": "Across all parameter configurations, MMDDPG exhibits consistently low costs with a "
          "remarkably smooth performance profile. [...] In contrast, other algorithms—"
          "particularly in the Pusher environment—show pronounced performance fluctuations "
          "as the gear and damping scales vary",
    "C4": "Since the adversary seeks to maximize the cumulative cost, it can increase the "
          "objective arbitrarily by enlarging the disturbance magnitude in the absence of "
          "explicit regularization. [...] By penalizing the disturbance magnitude through "
          "$J_2$, the adversary is discouraged from generating extreme perturbations. As a "
          "result, the training process becomes more stable.",
    "A": "(issue 16, not the paper) The paper's claim is robustness against an adversary; "
         "against the worst force attacker the project can find for each frozen policy (a "
         "DDPG attacker trained on it, or a simple state-feedback push, docs/attack.md), "
         "MMDDPG's cost should rise the least.",
    "nominal": "(SPEC §6, not the paper) Our DDPG should land within seed noise of "
               "Stable-Baselines3 DDPG at the paper's settings.",
}


def _lower(boot: Bootstrap, ma, mb, env, protocol, a, b
           ) -> tuple[Stat, Stat, frozenset, Optional[str]]:
    """The comparison rule on score matrices: difference of means, P(lower), the possible
    verdicts (both CIs must agree), lean."""
    d = boot.diff(grid_mean, ma, mb, "mean", env, protocol, a, b)
    p = boot.improvement(ma, mb, env, protocol, a, b)
    pa = possible_below(d, 0.0)
    pp = possible_below(Stat(-p.value, -p.high, -p.low, p.mc_high, p.mc_low), -0.5)  # P > ½
    if not has_enough_seeds(ma, mb):  # too few seeds: no verdict and no lean
        return d, p, frozenset({UNRESOLVED}), None
    verdicts = frozenset(va if va == vp else UNRESOLVED for va in pa for vp in pp)
    leans = {lean(va, vp) for va in pa for vp in pp}
    if len(verdicts) > 1 or len(leans) > 1:
        return d, p, verdicts, (AT_THRESHOLD_LEAN if len(leans) > 1 and len(verdicts) == 1
                                else None)
    return d, p, verdicts, leans.pop()


def settle(ev: Evidence, compute: Callable) -> tuple:
    """``compute(boot)`` (a tuple ending in the possible verdicts and the lean) with the
    study's bootstrap, and again with ``REFINE`` times its replicates when the first is at
    the threshold: more draws decide every statement whose bound is not really at it."""
    out = compute(ev.boot)
    if len(out[-2]) > 1 or out[-1] == AT_THRESHOLD_LEAN:
        out = compute(ev.boot.more(REFINE))
    return out


def lower_cost(ev: Evidence, env, protocol, a, b) -> Statement:
    """A's mean cost over the grid is lower than B's (difference of means and P(better))."""
    d, p, possible, leaning = settle(ev, lambda boot: _lower(
        boot, ev.matrix(env, protocol, a), ev.matrix(env, protocol, b), env, protocol, a, b))
    la, lb = report.algo_label(a), report.algo_label(b)
    return Statement(f"{la} has a lower mean cost than {lb} ({env}, {protocol})",
                     "difference of grid means; P(cost lower)",
                     [(f"mean {la} − mean {lb}", d), (f"P({la} < {lb})", p)],
                     decided(possible), leaning, possible)


def smaller(ev: Evidence, fn, what: str, env, protocol, a, b, *, ratio=False,
            paired=False) -> Statement:
    """A's ``fn`` statistic is smaller than B's (CI of the ratio vs 1, or difference vs 0);
    ``paired``: of the episode-paired shifts from nominal instead of the costs."""
    get = ev.shifts if paired else ev.matrix
    ma, mb = get(env, protocol, a), get(env, protocol, b)
    la, lb = report.algo_label(a), report.algo_label(b)
    name = f"{what} {la} / {lb}" if ratio else f"{what} {la} − {lb}"

    def compute(boot):
        if ratio:
            s = boot.ratio(fn, ma, mb, what, env, protocol, a, b)
            return s, possible_below(s, 1.0), None
        s = boot.diff(fn, ma, mb, what, env, protocol, a, b)
        return s, possible_below(s, 0.0), None

    s, possible, _ = settle(ev, compute)
    if not has_enough_seeds(ma, mb):
        possible = frozenset({UNRESOLVED})
    return Statement(f"{la} has a smaller {what} than {lb} ({env}, {protocol})",
                     ("ratio" if ratio else "difference") + f" of {what}", [(name, s)],
                     decided(possible), possible=possible)


def _ordered_union(pairs) -> list[str]:
    return list(dict.fromkeys(x for p in pairs for x in p))


def _seeds(ev: Evidence, env: str, protocol: str, algos) -> int:
    return min((ev.matrix(env, protocol, a).shape[0] for a in algos), default=0)


def _claim(ev: Evidence, key: str, title: str, pairs, env: str, protocol: str,
           statements: Callable) -> Claim:
    """A claim made of ``statements(a, b)`` for each pair whose algorithms are bundled."""
    claim = Claim(key, title, QUOTES[key.split()[0]])
    _, claim.flat = ev.flatness(env, protocol)
    if not claim.flat and (scale := ev.scale(env, protocol)):
        claim.notes.append(scale)
    wanted = _ordered_union(pairs)
    missing = [x for x in wanted if not ev.has(env, protocol, x)]
    if missing:
        claim.lacking.append(f"not in the bundle for {env} {protocol}: "
                             + ", ".join(map(report.algo_label, missing)))
    for a, b in pairs:
        if a not in missing and b not in missing:
            claim.statements += statements(a, b)
    claim.seeds = _seeds(ev, env, protocol, [x for x in wanted if x not in missing])
    if not claim.statements:
        claim.missing = f"{env} {protocol}: nothing to compare"
    return claim


def claim_c1(ev: Evidence) -> Claim:
    env, protocol = "reacher", "disturbance"
    pairs = [(a, b) for a in ("mmddpg", "rarl") for b in ("ddpg", "pr_ddpg", "nr_ddpg")]
    return _claim(ev, "C1", "Reacher, force grid: MMDDPG and RARL low cost and small variance; "
                  "DDPG, PR-DDPG, NR-DDPG more sensitive", pairs, env, protocol,
                  lambda a, b: [lower_cost(ev, env, protocol, a, b),
                                smaller(ev, error_bar, "error bar", env, protocol, a, b,
                                        ratio=True),
                                smaller(ev, grid_mean, "sensitivity", env, protocol, a, b,
                                        paired=True)])


def claim_c2(ev: Evidence) -> Claim:
    env, protocol = "pusher", "disturbance"
    pairs = [("mmddpg", b) for b in BASELINES]

    def statements(a, b):
        out = [lower_cost(ev, env, protocol, a, b),
               smaller(ev, error_bar, "error bar", env, protocol, a, b, ratio=True)]
        return out

    return _claim(ev, "C2", "Pusher, force grid: MMDDPG lowest cost and variance; RARL higher "
                  "cost, much larger variance; PR-DDPG, NR-DDPG notably worse", pairs, env,
                  protocol, statements)


def claim_c3(ev: Evidence) -> list[Claim]:
    out = []
    for env in ("reacher", "pusher"):
        protocol = "mismatch"
        if not ev.has(env, protocol, "mmddpg"):
            continue
        pairs = [("mmddpg", b) for b in BASELINES]
        c = _claim(ev, f"C3 {env}", f"{env}, gear × damping grid: MMDDPG lowest mean, lowest worst "
                   "cell, smallest spread across cells", pairs, env, protocol,
                   lambda a, b, env=env: [
                       lower_cost(ev, env, "mismatch", a, b),
                       smaller(ev, worst_cell, "worst cell", env, "mismatch", a, b),
                       smaller(ev, cell_spread, "spread across cells", env, "mismatch", a, b)])
        out.append(c)
    return out


def claim_c4(ev: Evidence, bundle: Path, envs: Sequence[str] | None = None) -> Claim:
    """C4 on ``envs`` (default: every env of the bundle)."""
    claim = Claim("C4", "the fractional objective keeps the adversary from running away or "
                  "collapsing (MMDDPG vs RARL, adversary force and saturation in training)",
                  QUOTES["C4"])
    ends = {}
    for env in (ev.study.envs if envs is None else envs):
        for algo in ("mmddpg", "rarl"):
            end = adversary_end_state(bundle, env, algo)
            if end is None:  # RARL's is only shown beside MMDDPG's; MMDDPG's is judged
                (claim.lacking if algo == "mmddpg" else claim.notes).append(
                    f"{env} {report.algo_label(algo)}: no adversary diagnostics in the bundle")
                continue
            ends[(env, algo)] = end
            sat = end[["saturation"]].to_numpy()
            norm = end[["norm"]].to_numpy()
            s = ev.boot.one(grid_mean, sat, "sat", env, algo)
            n = ev.boot.one(grid_mean, norm, "norm", env, algo)
            label = report.algo_label(algo)
            stats = [(f"{label} final saturation", s), (f"{label} final norm / largest", n)]
            if algo != "mmddpg":  # RARL: shown side by side, judged by nothing
                claim.notes.append(f"{env} {label}: final saturation {s.text()}, final force "
                                   f"norm / largest {n.text()}")
                continue
            enough = has_enough_seeds(sat)
            runaway = possible_below(s, RUNAWAY_SATURATION) if enough else {UNRESOLVED}
            claim.statements.append(Statement(
                f"{label}'s adversary does not run away ({env}): final saturation below "
                f"{RUNAWAY_SATURATION:g}", "mean over seeds, last "
                f"{FINAL_PHASE:.0%} of training", stats[:1],
                decided(frozenset(runaway)), possible=frozenset(runaway)))
            flip = {HOLDS: CONTRADICTED, CONTRADICTED: HOLDS, UNRESOLVED: UNRESOLVED}
            collapse = (frozenset(flip[v] for v in possible_below(n, COLLAPSE_NORM))
                        if has_enough_seeds(norm) else frozenset({UNRESOLVED}))
            claim.statements.append(Statement(
                f"{label}'s adversary does not collapse ({env}): final force norm above "
                f"{COLLAPSE_NORM:g} of its largest value", "mean over seeds, last "
                f"{FINAL_PHASE:.0%} of training", stats[1:], decided(collapse),
                possible=collapse))
            claim.seeds = len(end) if not claim.seeds else min(claim.seeds, len(end))
        if (env, "mmddpg") in ends and (env, "rarl") in ends:
            d = ev.boot.diff(grid_mean, ends[(env, "mmddpg")][["saturation"]].to_numpy(),
                             ends[(env, "rarl")][["saturation"]].to_numpy(), "satdiff", env)
            claim.notes.append(f"{env}: final saturation MMDDPG − RARL {d.text()}")
    if not claim.statements:
        claim.missing = "no MMDDPG run with adversary diagnostics is bundled"
    return claim


#: What each attack condition a claim can be judged on is called in CLAIMS.md.
ATTACK_UNDER = {"worst": "the worst case (the strongest of the trained attacker and the "
                         "task's state-feedback family)",
                "attacker": "a trained attacker"}


def lower_rise(ev: Evidence, env: str, a: str, b: str, bounds: Sequence[float],
               condition: str = "worst") -> Statement:
    """A's cost rises less than B's under ``condition`` (``worst``: the protocol's worst
    case; ``attacker``: the trained attacker alone), over ``bounds``. Both conditions
    resample the same seeds (one RNG stream), so their verdicts compare pairwise."""
    d, p, possible, leaning = settle(ev, lambda boot: _lower(
        boot, ev.attack_rise(env, a, bounds, condition),
        ev.attack_rise(env, b, bounds, condition), env, "attack", a, b))
    la, lb = report.algo_label(a), report.algo_label(b)
    at = ", ".join(f"{x:g} N" for x in bounds)
    return Statement(f"{la}'s cost rises less than {lb}'s under {ATTACK_UNDER[condition]} "
                     f"({env}, bounds {at})",
                     "difference of mean rises over the bounds; P(rise lower)",
                     [(f"rise {la} − rise {lb}", d), (f"P({la} < {lb})", p)],
                     decided(possible), leaning, possible)


ATTACK_TITLE = ("worst-case attacker: MMDDPG's cost rises least (rise: the mean cost against "
                "the strongest attacker found minus the nominal one, over the nominal one's "
                "magnitude)")


def claim_attack(ev: Evidence, envs: Sequence[str] | None = None) -> list[Claim]:
    """Per env of ``envs`` (default: every env of the bundle), MMDDPG's rise under the
    trained attacker against every attacked baseline; one not-evaluated claim when the
    bundle holds no attack results."""
    if ev.study.attack.empty:
        return [Claim("A", ATTACK_TITLE, QUOTES["A"],
                      missing="the bundle holds no attack results (a study with "
                      "protocols=[disturbance,mismatch,attack], or recipes/bundle.py attack)")]
    out = []
    for env in (ev.study.envs if envs is None else envs):
        attacked = [x for x in ev.study.algos(env) if ev.attack_bounds(env, x)]
        claim = Claim(f"A {env}", f"{env}, {ATTACK_TITLE}", QUOTES["A"])
        bases = [x for x in attacked if x != "mmddpg"]
        if "mmddpg" not in attacked or not bases:
            has = ", ".join(map(report.algo_label, attacked)) or "none"
            claim.missing = (f"{env}: needs the attack results of MMDDPG and of a baseline "
                             f"(attacked: {has})")
            out.append(claim)
            continue
        unattacked = [x for x in ev.study.algos(env) if x not in attacked]
        if unattacked:
            claim.lacking.append(f"{env}: not attacked: "
                                 + ", ".join(map(report.algo_label, unattacked)))
        worst = all(ev.has_worst(env, x) for x in attacked)
        condition = "worst" if worst else "attacker"
        if not worst:
            claim.notes.append("judged on the trained attacker alone: the bundle's attack "
                               "tables of this env lack the worst case (recipes/worst_case.py "
                               "adds it)")
        seeds = []
        for b in bases:
            bounds = sorted(set(ev.attack_bounds(env, "mmddpg")) & set(ev.attack_bounds(env, b)))
            if not bounds:
                claim.lacking.append(f"{report.algo_label(b)}: no bound in common with MMDDPG")
                continue
            claim.statements.append(lower_rise(ev, env, "mmddpg", b, bounds, condition))
            seeds += [ev.attack_rise(env, x, bounds, condition).shape[0]
                      for x in ("mmddpg", b)]
            if worst:  # what the verdict was against the trained attacker alone
                alone = lower_rise(ev, env, "mmddpg", b, bounds, "attacker")
                d, p = alone.stats[0][1], alone.stats[1][1]
                claim.notes.append(
                    f"against the trained attacker alone, MMDDPG vs {report.algo_label(b)}: "
                    f"{alone.verdict}{f' ({alone.lean})' if alone.lean else ''}; "
                    f"rise difference {d.text()}, P(lower) {p.text()}")
        for x in attacked:
            bounds = ev.attack_bounds(env, x)
            parts = ([("worst case", "worst"), ("trained attacker", "attacker")] if worst
                     else [("attacker", "attacker")])  # without a family: as it always was
            for name, cond in parts:
                rise = ev.attack_rise(env, x, bounds, cond).mean(axis=0)
                claim.notes.append(f"{report.algo_label(x)}: mean rise under the {name} "
                                   + ", ".join(f"{100 * r:+.1f} % at {b:g} N"
                                               for b, r in zip(bounds, rise)))
        claim.seeds = min(seeds, default=0)
        if not claim.statements:
            claim.notes.append("nothing to compare")
        out.append(claim)
    return out
