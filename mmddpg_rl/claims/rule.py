"""The verdict rule, as code and as the text CLAIMS.md prints (``RULE``), side by side: a
change to one is made next to the other.

A statement's verdict comes from where its CI lies against a threshold (``possible_below``,
``below``), allowing for the bounds' Monte Carlo errors (``AT_Z``) and the seeds it has
(``MIN_SEEDS``); a claim's from its statements' (``combine``, ``combine_possible``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .statistics import Stat

HOLDS, CONTRADICTED, UNRESOLVED, NO_VERDICT = ("holds", "contradicted", "not resolved",
                                                "no verdict")
AT_THRESHOLD = "at the threshold"
#: a bound this many Monte Carlo standard errors from its threshold or closer does not
#: decide (issue 32: over 30 bootstrap seeds some marks flipped at 2,000 replicates)
AT_Z = 4.0
NOT_EVALUATED = "not evaluated"
#: a grid whose across-seed mean costs move less than this (discounted cost) for every
#: algorithm does not separate anything: "identical to the third decimal"
FLAT_TOL = 1e-3
#: fewer training seeds than this on either side of a statement: not resolved
MIN_SEEDS = 3

#: The rule in words (CLAIMS.md's "Verdict rule"). The path it names is the one published
#: with the study's CLAIMS.md, which regenerates byte for byte.
RULE = f"""Fixed in `mmddpg_rl/claims/rule.py` before the full study's numbers were seen:

- a comparison "A has a lower cost than B" **holds** when the CI of the difference of means
  (A − B) lies below 0 *and* the CI of P(cost_A < cost_B) lies above ½; it is
  **contradicted** when both lie on the other side; otherwise it is **not resolved** at
  this many seeds;
- a variance comparison "A varies less than B" holds when the CI of the ratio of
  across-seed standard deviations (A / B) lies below 1, is contradicted when it lies above
  1, else is not resolved; other "lower than" statistics (worst cell, spread, sensitivity)
  use the CI of their difference the same way;
- a statement with fewer than ``MIN_SEEDS`` training seeds on either side is **not
  resolved**, whatever its CI: a bootstrap over one or two seeds has (almost) no spread;
- the attack claim (ours, issue 16) compares each seed's *rise* under the attack
  protocol's worst case (its mean cost against the strongest of the trained attacker's
  seeds and the task's state-feedback family, minus its nominal mean cost, over the
  nominal cost's magnitude: ÷ nominal − 1 where costs are positive, docs/attack.md;
  a bundle attacked before the family existed: under the trained attacker), the attack
  bounds taken as the configurations, by the comparison rule; a bundle without attack
  results leaves it **not evaluated**;
- a claim holds when all its statements hold, is contradicted when any is contradicted, and
  is otherwise not resolved; a claim one of whose statements the bundle cannot give (an
  algorithm it compares is not bundled, or not attacked) cannot hold: it is contradicted
  when a statement it has is, and otherwise **not evaluated**;
- a CI bound is a bootstrap estimate with its own Monte Carlo error (from the
  replicates' order statistics around the bound). A statement whose verdict would change
  if a deciding bound moved by {AT_Z:g} such errors is marked **at the threshold** instead
  of being decided by the bootstrap's RNG seed; so is a claim whose verdict depends on such
  a statement;
- a protocol whose every algorithm's across-seed mean cost moves less than {FLAT_TOL:g}
  over the whole grid cannot separate robustness at all: its claim gets no verdict, and
  CLAIMS.md says so with the number.

Sensitivity (how far a protocol moves a policy's cost from its nominal cost) is *paired*:
each configuration's episode is compared with the nominal episode of the same reset seed
(common random numbers: the first episodes of every configuration and protocol share reset
seeds), so the spread of costs between episodes (Reacher's target position) cancels instead
of showing up as a shift between a 500-episode and a 100-episode mean."""
LEANING = ("**Leaning** (added after the full study's numbers were seen, so it decides "
           "nothing): a comparison left not resolved because only one of its two CIs, the "
           "difference's or P(lower)'s, is past its threshold is marked *leans holds* or "
           "*leans contradicted* in its table and counted in the summary. It shows where more "
           "seeds may decide; no verdict above or below uses it.")


def possible_below(stat: Stat, threshold: float) -> frozenset[str]:
    """The verdicts of "the CI lies below ``threshold``" (``holds``; above: ``contradicted``;
    else ``not resolved``) that the CI's bounds allow when each may move by ``AT_Z`` of
    its Monte Carlo errors: one verdict when the bootstrap's RNG cannot change it."""
    hi_m, lo_m = AT_Z * np.nan_to_num(stat.mc_high), AT_Z * np.nan_to_num(stat.mc_low)
    out = set()
    if stat.high - hi_m < threshold:
        out.add(HOLDS)
    if stat.low + lo_m > threshold:
        out.add(CONTRADICTED)
    if stat.high + hi_m >= threshold and stat.low - lo_m <= threshold:
        out.add(UNRESOLVED)
    return frozenset(out or {UNRESOLVED})  # NaN bounds: nothing decides


def decided(possible: frozenset[str]) -> str:
    """The one possible verdict, else ``at the threshold``."""
    return next(iter(possible)) if len(possible) == 1 else AT_THRESHOLD


def below(stat: Stat, threshold: float) -> str:
    """``holds`` if the CI lies below ``threshold``, ``contradicted`` if above, ``at the
    threshold`` if the bootstrap's Monte Carlo error could tip it (``possible_below``)."""
    return decided(possible_below(stat, threshold))


def has_enough_seeds(*matrices: np.ndarray) -> bool:
    return min(len(m) for m in matrices) >= MIN_SEEDS


def enough_seeds(verdict: str, *matrices: np.ndarray) -> str:
    """``verdict``, or not resolved when a side has fewer than ``MIN_SEEDS`` seeds."""
    return verdict if has_enough_seeds(*matrices) else UNRESOLVED


def combine(verdicts: Sequence[str]) -> str:
    if not verdicts:
        return UNRESOLVED
    if CONTRADICTED in verdicts:
        return CONTRADICTED
    return HOLDS if all(v == HOLDS for v in verdicts) else UNRESOLVED


def combine_possible(possibles: Sequence[frozenset[str]]) -> frozenset[str]:
    """Every verdict ``combine`` can give when each statement takes any of its possible
    verdicts (all holds -> holds; any contradicted -> contradicted; else not resolved)."""
    if not possibles:
        return frozenset({UNRESOLVED})
    out = set()
    if any(CONTRADICTED in p for p in possibles):
        out.add(CONTRADICTED)
    if not any(p == {CONTRADICTED} for p in possibles):
        if all(HOLDS in p for p in possibles):
            out.add(HOLDS)
        if any(UNRESOLVED in p for p in possibles):
            out.add(UNRESOLVED)
    return frozenset(out)


def lean(by_difference: str, by_p: str) -> Optional[str]:
    """Which way a comparison that the rule leaves unresolved points, when only one of its
    two CIs is past its threshold; ``None`` when both agree. Descriptive: no verdict uses it
    (it was added after the full study's numbers were seen)."""
    if by_difference == by_p:
        return None
    if UNRESOLVED not in (by_difference, by_p):
        return "the two CIs point opposite ways"
    side, which = ((by_difference, "the difference") if by_p == UNRESOLVED
                   else (by_p, "P(lower)"))
    return f"leans {side}: only the CI of {which} is past its threshold"


AT_THRESHOLD_LEAN = ("lean at the threshold: whether it leans depends on the bootstrap's "
                     "draws (a bound within its Monte Carlo error of its threshold)")


@dataclass
class Statement:
    text: str
    statistic: str
    stats: list[tuple[str, Stat]]  # (name, value with CI)
    verdict: str
    lean: Optional[str] = None  # see ``lean``: where an unresolved comparison points
    # the verdicts the bounds' Monte Carlo errors allow (``possible_below``); one unless
    # the verdict is at the threshold
    possible: Optional[frozenset] = None

    def __post_init__(self):
        if self.possible is None:
            if self.verdict == AT_THRESHOLD:
                raise ValueError("a statement at the threshold needs its possible verdicts")
            self.possible = frozenset({self.verdict})


@dataclass
class Claim:
    key: str
    title: str
    quote: str
    statements: list[Statement] = field(default_factory=list)
    flat: Optional[str] = None  # why the protocol cannot separate (then no verdict)
    notes: list[str] = field(default_factory=list)
    seeds: int = 0
    missing: Optional[str] = None  # what data it lacks (then not evaluated)
    # statements the claim is a conjunction of that the bundle cannot give yet (an
    # algorithm not trained, not attacked): it cannot hold on the others alone, so it is
    # contradicted by one of those or else not evaluated
    lacking: list[str] = field(default_factory=list)

    @property
    def verdict(self) -> str:
        if self.missing:
            return NOT_EVALUATED
        if self.flat:
            return NO_VERDICT
        absent = [frozenset({UNRESOLVED})] if self.lacking else []
        v = decided(combine_possible([s.possible for s in self.statements] + absent))
        if v == UNRESOLVED and self.lacking:
            return NOT_EVALUATED
        seeds = f"{self.seeds} seed" + ("" if self.seeds == 1 else "s")
        return f"not resolved at {seeds}" if v == UNRESOLVED else v

    def tally(self) -> str:
        """How many statements hold / are contradicted / are not resolved, and how many of
        the unresolved ones lean (``lean``), for the summary table."""
        n = {v: sum(s.verdict == v for s in self.statements)
             for v in (HOLDS, CONTRADICTED, UNRESOLVED, AT_THRESHOLD)}
        leans = [s.lean.split(":")[0] for s in self.statements if s.lean]
        text = f"{n[HOLDS]} / {n[CONTRADICTED]} / {n[UNRESOLVED]} / {n[AT_THRESHOLD]}"
        return text + "".join(f"; {leans.count(x)} {x}" for x in dict.fromkeys(leans))
