"""The claims' statistics: what each statement measures on a score matrix
``[..., seeds, configurations]``, and the seed bootstrap that gives it a CI with the Monte
Carlo error of each bound."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .. import report
from ..config import ClaimsConfig

#: bootstrap replicates: enough that every bound's Monte Carlo error is small next to the
#: CIs (CLAIMS.md prints the largest)
DEFAULT_REPS = ClaimsConfig.bootstrap_reps  # the config's default, set there


def grid_mean(m):  # [..., seeds, configs] -> [...]
    return m.mean(axis=(-2, -1))


def error_bar(m):
    """Mean over configurations of the across-seed std (ddof=1): the paper's error bars."""
    return m.std(axis=-2, ddof=1).mean(axis=-1)


def worst_cell(m):
    """Mean over seeds of each seed's worst configuration."""
    return m.max(axis=-1).mean(axis=-1)


def cell_spread(m):
    """Mean over seeds of each seed's std across configurations (how uneven the grid is)."""
    return m.std(axis=-1).mean(axis=-1)


@dataclass
class Stat:
    value: float
    low: float
    high: float
    mc_low: float = 0.0  # Monte Carlo standard error of ``low`` (``mc_error``)
    mc_high: float = 0.0  # ... of ``high``

    def text(self, digits: int = 3) -> str:
        f = report.fmt_num
        return f"{f(self.value, digits)} [{f(self.low, digits)}, {f(self.high, digits)}]"

    @property
    def mc(self) -> float:
        """The larger Monte Carlo error of the two bounds (0 for a point without CI)."""
        return float(np.nanmax([self.mc_low, self.mc_high, 0.0]))


def mc_error(samples: np.ndarray, q: float) -> float:
    """Monte Carlo standard error of the ``q``-quantile of ``samples`` (bootstrap
    replicates), distribution-free: half the distance between the order statistics at
    ``B·q ± sqrt(B·q·(1 − q))``, the ranks within which the quantile of another draw of
    ``B`` replicates falls about two times in three. Infinite replicates give ``inf``."""
    s = np.sort(samples[~np.isnan(samples)])
    n = len(s)
    if n < 2:
        return np.nan
    half = np.sqrt(n * q * (1 - q))
    lo = s[int(np.clip(np.floor(n * q - half), 0, n - 1))]
    hi = s[int(np.clip(np.ceil(n * q + half), 0, n - 1))]
    if lo == hi:  # also two equal infinities
        return 0.0
    return float((hi - lo) / 2)


def ci(samples: np.ndarray, confidence: float, method: str = "inverted_cdf"
       ) -> tuple[float, float, float, float]:
    """``(low, high, mc_low, mc_high)``: the CI's bounds (``report.bootstrap_ci``, the one
    CI helper) and their Monte Carlo errors, NaN replicates left out. ``inverted_cdf``
    picks replicate values (no interpolation), so an infinite ratio replicate stays one."""
    samples = samples[~np.isnan(samples)]
    if not len(samples):
        return np.nan, np.nan, np.nan, np.nan
    low, high = report.bootstrap_ci(samples, confidence, method=method)
    qs = [(1 - confidence) / 2, (1 + confidence) / 2]
    return low, high, mc_error(samples, qs[0]), mc_error(samples, qs[1])


#: replicates drawn at once (memory: a chunk of a 10-seed, 25-cell grid is 40 MB)
CHUNK = 20_000
#: a statement at the threshold is drawn again with this many times the replicates (its
#: bounds' Monte Carlo errors ~3 times smaller) before it is left at the threshold
REFINE = 10


class Bootstrap:
    """Seed bootstrap with one generator per named statistic (``report.named_rng``), drawn in
    chunks of ``CHUNK`` replicates (one chunk: the draws of a single call)."""

    def __init__(self, reps: int, seed: int, confidence: float):
        self.reps, self.seed, self.confidence = reps, seed, confidence

    def more(self, factor: int) -> "Bootstrap":
        return Bootstrap(self.reps * factor, self.seed, self.confidence)

    def _chunks(self):
        return [min(CHUNK, self.reps - start) for start in range(0, self.reps, CHUNK)]

    def _replicates(self, fn: Callable, m: np.ndarray, rng) -> list[np.ndarray]:
        return [fn(report.resample_seeds(m, k, rng)) for k in self._chunks()]

    def one(self, fn: Callable, m: np.ndarray, *names: str) -> Stat:
        boot = self._replicates(fn, m, report.named_rng(self.seed, *names))
        return Stat(float(fn(m)), *ci(np.concatenate(boot), self.confidence))

    def _pair(self, fn, a, b, names) -> tuple[np.ndarray, np.ndarray]:
        ra, rb = report.named_rng(self.seed, "a", *names), report.named_rng(self.seed, "b", *names)
        return (np.concatenate(self._replicates(fn, a, ra)),
                np.concatenate(self._replicates(fn, b, rb)))

    def diff(self, fn, a, b, *names) -> Stat:
        ba, bb = self._pair(fn, a, b, names)
        return Stat(float(fn(a) - fn(b)), *ci(ba - bb, self.confidence))

    def ratio(self, fn, a, b, *names) -> Stat:
        ba, bb = self._pair(fn, a, b, names)
        with np.errstate(divide="ignore", invalid="ignore"):
            boot = ba / bb
            point = float(fn(a) / fn(b)) if fn(b) != 0 else (np.nan if fn(a) == 0 else np.inf)
        return Stat(point, *ci(boot, self.confidence))

    def improvement(self, a, b, *names) -> Stat:
        rng = report.named_rng(self.seed, "poi", *names)
        parts = [report.improvement_samples(a, b, reps=k, rng=rng) for k in self._chunks()]
        # linear quantiles, as the report's table of P(lower) has them
        samples = np.concatenate([p[1] for p in parts])
        return Stat(parts[0][0], *ci(samples, self.confidence, method="linear"))
