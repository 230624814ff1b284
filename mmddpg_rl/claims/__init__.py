"""The paper's result claims, checked one by one against a results bundle (``CLAIMS.md``).

Every claim is split into *statements* that a statistic can decide ("MMDDPG's mean cost is
lower than DDPG's on the Pusher force grid"). Each statistic is computed over training
seeds and carries a bootstrap CI that resamples seeds **jointly across configurations**
(``report.resample_seeds``), each algorithm's seeds independently of another's. The verdict
rule was fixed before any full-study number was seen; it lives, as code and as the text
CLAIMS.md prints, in :mod:`.rule` (``RULE``).

Sensitivity (how far a protocol moves a policy's cost from its nominal cost) is *paired*:
each configuration's episode is compared with the nominal episode of the same reset seed
(common random numbers), so the spread of costs between episodes cancels.

The package, bottom to top: :mod:`.statistics` (what a statement measures and the seed
bootstrap), :mod:`.rule` (the verdicts), :mod:`.evidence` (what a bundle holds, as the
statistics use it), :mod:`.paper` (the claims themselves), :mod:`.render` (CLAIMS.md and
the Hydra schema). Everything callers used from the single module it was is importable
from here.
"""

from __future__ import annotations

from .evidence import (FINAL_PHASE, SB3_DDPG_50K, SPREAD_SHARE, Evidence, Reference,
                       adversary_end_state, nominal_rows, sensitivity_rows)
from .check import ClaimsResult, check_claims, claims_of
from .paper import (ATTACK_TITLE, ATTACK_UNDER, BASELINES, COLLAPSE_NORM, QUOTES,
                    RUNAWAY_SATURATION, claim_attack, claim_c1, claim_c2, claim_c3, claim_c4,
                    lower_cost, lower_rise, smaller)
from .rarl_tasks import rarl_task_claims
from .render import markdown, write_claims
from .rule import (AT_THRESHOLD, AT_THRESHOLD_LEAN, AT_Z, CONTRADICTED, FLAT_TOL, HOLDS,
                   LEANING, MIN_SEEDS, NO_VERDICT, NOT_EVALUATED, RULE, UNRESOLVED, Claim,
                   Statement, below, combine, combine_possible, decided, enough_seeds,
                   has_enough_seeds, lean, possible_below)
from .statistics import (CHUNK, DEFAULT_REPS, REFINE, Bootstrap, Stat, cell_spread, ci,
                         error_bar, grid_mean, mc_error, worst_cell)

#: the module this package replaced exported all of these; callers and tests import them from here
__all__ = [
    "adversary_end_state", "AT_THRESHOLD", "AT_THRESHOLD_LEAN", "AT_Z", "ATTACK_TITLE",
    "ATTACK_UNDER", "BASELINES", "below", "Bootstrap", "cell_spread", "check_claims",
    "CHUNK", "ci", "Claim", "claim_attack", "claim_c1", "claim_c2", "claim_c3",
    "claim_c4", "claims_of", "ClaimsResult", "COLLAPSE_NORM", "combine",
    "combine_possible", "CONTRADICTED", "decided", "DEFAULT_REPS", "enough_seeds",
    "error_bar", "Evidence", "FINAL_PHASE", "FLAT_TOL", "grid_mean", "has_enough_seeds",
    "HOLDS", "lean", "LEANING", "lower_cost", "lower_rise", "markdown", "mc_error",
    "MIN_SEEDS", "NO_VERDICT", "nominal_rows", "NOT_EVALUATED", "possible_below",
    "QUOTES", "rarl_task_claims", "Reference", "REFINE", "RULE",
    "RUNAWAY_SATURATION", "SB3_DDPG_50K", "sensitivity_rows", "smaller", "SPREAD_SHARE",
    "Stat", "Statement", "UNRESOLVED", "worst_cell", "write_claims",
]
