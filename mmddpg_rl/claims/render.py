"""CLAIMS.md: the claims' summary, their statements with CIs and verdicts, the evidence's
tables, the versions behind the numbers and the rule (its Hydra schema is
:class:`mmddpg_rl.config.ClaimsConfig`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import report
from ..bundle_format import CALIBRATION
from ..evaluation import CALIBRATION_RESET_SEED
from .check import ClaimsResult, check_claims
from .paper import QUOTES
from .rarl_tasks import QUOTES as TASK_QUOTES
from .rule import AT_THRESHOLD, AT_Z, FLAT_TOL, LEANING, RULE

def _mc_line(res: ClaimsResult) -> str:
    """How large the bootstrap's Monte Carlo errors are, over every statement's bounds."""
    stats = [v for c in res.claims for s in c.statements for _, v in s.stats]
    if not stats:
        return ""
    worst = max(stats, key=lambda v: v.mc)
    width = [v.mc / (v.high - v.low) for v in stats
             if np.isfinite(v.mc) and np.isfinite(v.high - v.low) and v.high > v.low]
    at = sum(s.verdict == AT_THRESHOLD for c in res.claims for s in c.statements)
    return (f"Monte Carlo error of the CI bounds (each bound's standard error over bootstrap "
            f"draws, from the replicates' order statistics around it; column *MC error*): at "
            f"most {worst.mc:.2g}, and at most {100 * max(width, default=0):.2g} % of its "
            f"CI's width. A verdict that a bound moved by {AT_Z:g} such errors would change "
            f"is marked *{AT_THRESHOLD}* ({at} statement{'' if at == 1 else 's'}); no other "
            "mark depends on the bootstrap's seed.")


def _versions_lines(bundle: Path) -> list[str]:
    """What the bundle records of the installs behind its numbers, in CLAIMS.md's words."""
    return report.versions_lines(
        bundle, "runs; they were exported before runs recorded their versions",
        lambda e, ver, n: (f"- {e['env']} {' and '.join(e['protocols'])} tables re-evaluated "
                           f"under the lock (requirements/lock.txt): {ver}; commit "
                           f"{e['commit'][:12]} (`{e['command']}`, {n} runs)"))


def markdown(res: ClaimsResult) -> str:
    conf = f"{100 * res.boot.confidence:g}%"
    lines = _preamble_lines(res, conf) + _rule_lines() + _summary_lines(res)
    for c in res.claims:
        lines += _claim_lines(c, conf)
    lines += _sensitivity_lines(res, conf) + _nominal_lines(res, conf)
    return "\n".join(lines)


def _preamble_lines(res: ClaimsResult, conf: str) -> list[str]:
    """The title, where the numbers come from and how they are computed, the bootstrap's
    Monte Carlo error, the versions behind them."""
    return [f"# {res.title}: study `{res.study}`", "",
            f"From the results bundle `{res.bundle}` by `python recipes/claims.py "
            f"bundle={res.bundle}` (mmddpg_rl/claims/). Costs are discounted costs: lower "
            f"is better. Every value has a {conf} bootstrap CI over training seeds "
            f"({res.boot.reps} replicates, seed {res.boot.seed}; seeds resampled jointly "
            "across configurations, each algorithm's independently). Error bar: mean over "
            "configurations of the across-seed std of per-seed mean costs (the paper's "
            "error bars). Sensitivity: the mean change of cost from the nominal cost (no force, "
            "nominal gear and damping), each episode paired with the nominal episode of the "
            "same reset seed, per seed.", "", _mc_line(res), "",
            *_versions_lines(res.bundle)]


def _rule_lines() -> list[str]:
    return ["## Verdict rule", "", RULE, "", LEANING, ""]


def _summary_lines(res: ClaimsResult) -> list[str]:
    """One row per claim, and one per env's nominal check against SB3 DDPG."""
    return ["## Summary", ""] + report.md_table(
        ["claim", "what", "verdict",
         "statements: held / contradicted / not resolved / at the threshold"],
        [[c.key, c.title, f"**{c.verdict}**", c.tally() if c.statements else ""]
         for c in res.claims]
        + [[f"nominal {r['env']}", "our DDPG's nominal cost no worse than SB3 "
            "DDPG's (SPEC §6) beyond seed noise", f"**{r['reference'].verdict}**", ""]
           for r in res.nominal if r.get("reference")]
        + [[f"nominal {r['env']} {r['algo']}", f"our {report.algo_label(r['algo'])}'s cost "
            "no worse than SB3's at equal budget and settings beyond seed noise",
            f"**{r['same_budget'].verdict}**", ""]
           for r in res.nominal if r.get("same_budget") and r["same_budget"].verdict])


def _claim_lines(c, conf: str) -> list[str]:
    """A claim's section: the paper's words, its verdict (or why there is none), its notes
    and its statements' table."""
    lines = [f"## {c.key}: {c.title}", "", f"> {c.quote}", "",
             f"Verdict: **{c.verdict}**", ""]
    if c.missing:
        lines += [f"**Not evaluated:** {c.missing}.", ""]
    if c.lacking:
        lines += [f"**Incomplete:** {'; '.join(c.lacking)}. The claim needs every one of its "
                  "statements, so it cannot hold without these; a statement below that is "
                  "contradicted still contradicts it.", ""]
    if c.flat:
        lines += [f"**No verdict:** {c.flat}. The statements below compare costs that "
                  "the grid does not move; they measure nominal performance, not "
                  "robustness.", ""]
    lines += [f"- {n}" for n in c.notes] + ([""] if c.notes else [])
    if c.statements:
        lines += report.md_table(
            ["statement", "statistic", f"value [{conf} CI]", "MC error", "verdict"],
            [[s.text, s.statistic, "; ".join(f"{n} = {v.text()}" for n, v in s.stats),
              " ; ".join(f"{v.mc:.1g}" for _, v in s.stats), _statement_verdict(s)]
             for s in c.statements])
    return lines


def _statement_verdict(s) -> str:
    """The verdict, how it leans, and at the threshold what the draws allow it to be."""
    return (s.verdict + (f" ({s.lean})" if s.lean else "")
            + (" (" + " or ".join(sorted(s.possible)) + " by the draws)"
               if s.verdict == AT_THRESHOLD else ""))


def _sensitivity_lines(res: ClaimsResult, conf: str) -> list[str]:
    lines = ["## Sensitivity per protocol", "",
             "How far each protocol moves each algorithm's cost from its nominal cost, "
             "paired by episode (mean over seeds of the grid's mean shift, and of the worst "
             "configuration's shift; only the episodes whose reset seeds the nominal cell also "
             "played count: its first 100); range: max − min over configurations of the "
             "across-seed mean cost. The last column is the protocol's, not the row's: it "
             f"separates when any algorithm's range reaches {FLAT_TOL:g}.", ""]
    return lines + report.md_table(
        ["env", "protocol", "algorithm", "nominal", f"mean shift from nominal [{conf} CI]",
         f"worst configuration's shift [{conf} CI]", "range over grid",
         "protocol separates?"],
        [[r["env"], r["protocol"], report.algo_label(r["algo"]), report.fmt_num(r["nominal"], 3),
          r["sensitivity"].text(), r["worst"].text(), f"{r['range']:.3g}",
          f"no (range < {FLAT_TOL:g})" if r["flat"] else "yes"]
         for r in res.sensitivity])


def _nominal_lines(res: ClaimsResult, conf: str) -> list[str]:
    """Our nominal costs, one row per (env, algo), against SB3 DDPG's reference (SPEC §6)
    and, where the bundle has one, against SB3 trained here at the same budget and settings
    (issue 31); a bundle without the latter gets the SPEC §6 section alone, as it always
    did."""
    here = any(r.get("same_budget") for r in res.nominal)
    spec = any(r.get("reference") for r in res.nominal) or not here  # the section as it was
    heads = ["env", "algorithm", "seeds", f"nominal cost [{conf} CI]", "std over seeds"]
    lines = []
    if spec:
        heads += ["SB3 DDPG 50k", "no worse"]
        lines += _spec_text()
    if here:
        heads += ["SB3 here, same budget and settings: ours − SB3 [95 % Welch CI]", "no worse"]
        lines += _here_text(spec)
    rows = []
    for r in res.nominal:
        row = [r["env"], report.algo_label(r["algo"]), r["seeds"], r["stat"].text(),
               report.fmt_num(r["std"], 3)]
        if spec:
            ref = r.get("reference")
            row += [f"{ref.mean} ± {ref.std} (n={ref.seeds}); ours on {ref.on} "
                    f"{ref.ours.text()}; diff {ref.diff.text()}" if ref else "",
                    f"{ref.verdict}: {ref.relation}" if ref else ""]
        if here:
            row += _here_cells(r.get("same_budget"))
        rows.append(row)
    title = ("## Nominal performance vs SB3 DDPG (SPEC §6)" if spec
             else "## Nominal performance vs SB3 at equal budget and settings")
    return [title, ""] + lines + report.md_table(heads, rows)


def _spec_text() -> list[str]:
    return [f"> {QUOTES['nominal']}",
            "", "Nominal cost: the mismatch grid's gear = damping = 1 cell (no force). SB3 "
            "DDPG reference: 50k steps, 5 seeds, 50 episodes (SPEC §6); ours: the study's "
            "budget, so the check is one-sided: more training may lower the cost. Our DDPG "
            "is compared on the same episodes as SB3's (nominal, no force, reset seeds "
            f"{CALIBRATION_RESET_SEED} + i: each run's `{CALIBRATION}`, `recipes/bundle.py calibrate`) where "
            "the bundle has them, else on the nominal cell's (other reset seeds; the table "
            "says which). It holds when the CI of our mean minus the reference, widened by "
            "the reference's own 95 % half-width, does not lie above 0 (higher, worse, is "
            "contradicted).", ""]


def _here_text(after_spec: bool) -> list[str]:
    return ([f"> {TASK_QUOTES['SB3']}", ""]
            + ([] if after_spec else ["Nominal cost: the mismatch grid's gear = damping = 1 "
                                      "cell (no force), as in the claims above.", ""])
            + ["SB3's DDPG and TD3 trained here by `recipes/sb3_reference.py` with each "
               "bundled run's own settings and seed number (the bundle's `sb3_reference.csv`; "
               "`sb3_reference.md` has the same numbers), both played on the reference "
               f"episodes (nominal, no force, reset seeds {CALIBRATION_RESET_SEED} + i: each "
               f"run's `{CALIBRATION}`). The column gives our mean ± std over seeds and SB3's, "
               "and our mean minus SB3's with a 95 % Welch t-interval from the two samples of "
               "per-seed means. It holds when that interval does not lie above 0: within seed "
               "noise, or lower (better); higher, worse, is contradicted. Shown beside the "
               "claims, it decides none of them.", ""])


def _here_cells(sb) -> list[str]:
    if sb is None:
        return ["", ""]
    sides = (f"ours {report.fmt_pm(*sb.ours, digits=3)}, SB3 {report.fmt_pm(*sb.sb3, digits=3)}"
             f" (n={sb.seeds})")
    if sb.diff is None:
        return [sides, sb.relation]
    return [f"{sides}; diff {sb.diff.text()}", f"{sb.verdict}: {sb.relation}"]


def write_claims(bundle: str | Path, out: str | Path | None = None, **kwargs) -> Path:
    res = check_claims(bundle, **kwargs)
    path = Path(out) if out is not None else Path(bundle) / "CLAIMS.md"
    path.write_text(markdown(res) + "\n")
    return path
