"""Which claims a bundle is checked against, and the result: the RARL-task study's (R1–R4,
P: :mod:`.rarl_tasks`) on RARL's tasks, the paper's (C1–C4, A) on every other env; a bundle
holding both kinds gets both, each on its own envs, under the paper's title."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .. import report
from ..bundle import load_bundle
from ..errors import bad_value
from .evidence import Evidence, nominal_rows, sensitivity_rows
from .paper import claim_attack, claim_c1, claim_c2, claim_c3, claim_c4
from .rarl_tasks import rarl_task_claims, task_envs
from .rule import Claim
from .statistics import DEFAULT_REPS, Bootstrap

PAPER_TITLE = "The paper's claims, checked"
RARL_TASKS_TITLE = "MMDDPG on RARL's tasks: the claims, checked"


@dataclass
class ClaimsResult:
    bundle: Path
    study: str
    claims: list[Claim]
    sensitivity: list[dict]
    nominal: list[dict]
    boot: Bootstrap
    title: str = PAPER_TITLE  # CLAIMS.md's heading: which claim set it checks


def check_claims(bundle: str | Path, *, reps: int = DEFAULT_REPS, seed: int = 0,
                 confidence: float = 0.95) -> ClaimsResult:
    """Every claim's statements, statistics and verdicts, from ``bundle``."""
    if isinstance(reps, bool) or not isinstance(reps, int) or reps < 1:
        raise bad_value("bootstrap_reps", reps, "an integer >= 1")
    if not 0 < confidence < 1:
        raise bad_value("confidence", confidence, "a number in (0, 1)")
    root = Path(bundle)
    return claims_of(load_bundle(root), root, Bootstrap(reps, seed, confidence))


def claims_of(study: report.Study, root: Path, boot: Bootstrap) -> ClaimsResult:
    """``check_claims`` on a study already loaded from the bundle ``root``."""
    ev = Evidence(study, boot, root)
    claims: list[Claim] = []
    tasks = task_envs(ev)
    others = [env for env in study.envs if env not in tasks]  # the paper's claims judge these
    if others or not tasks:
        if ev.has("reacher", "disturbance", "mmddpg"):
            claims.append(claim_c1(ev))
        if ev.has("pusher", "disturbance", "mmddpg"):
            claims.append(claim_c2(ev))
        claims += claim_c3(ev)
        claims.append(claim_c4(ev, root, others))
        claims += claim_attack(ev, others)
    title = PAPER_TITLE if others or not tasks else RARL_TASKS_TITLE
    if tasks:
        claims += rarl_task_claims(ev, root)
    return ClaimsResult(root, study.label, claims, sensitivity_rows(ev), nominal_rows(ev),
                        ev.boot, title)
