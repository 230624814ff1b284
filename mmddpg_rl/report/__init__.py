"""The study report, from the MLflow store alone (SPEC §4–§5), in three parts: loading
(:mod:`.loading`), statistics (:mod:`.statistics`) and rendering (:mod:`.render`), with
its Hydra schema in :mod:`.schema`.

``load_study`` finds the finished, evaluated training runs of a study (tag ``study``) and
reads back what training and evaluation stored: the per-configuration tables
``eval/<protocol>.csv`` and the learning curve ``train/episode_discounted_cost``.
``compute_tables`` turns them into the paper's numbers (mean ± std across seeds per
configuration, worst case over each grid) and robust aggregates in the style of ``rliable``
(IQM with seed-bootstrap CIs, probability that MMDDPG improves on each baseline);
``write_report`` writes ``results.md``, ``results.csv`` and the figures. Runs evaluated on
the attack protocol too (``eval/attack.csv``, docs/attack.md) add a trained-attacker table
and bar chart per env (``attack_summary``).

Every number is a discounted cost: **lower is better**. ``rliable`` assumes higher is better,
so the probability of improvement is computed on negated costs, i.e.
``P(MMDDPG) = P(cost_MMDDPG < cost_baseline)`` (ties count one half).
"""

from ..run_tags import attack_metrics, attack_stamp  # the report's cache keys on them
from ..config import DEFAULT_EXPERIMENT
from .common import (ALGO_LABELS, ALGO_ORDER, ALL_CONFIG_COLUMNS, CURVE_METRIC,
                     ENV_ORDER, REFERENCE, algo_label, config_label, ordered)
from .loading import (ATTACK_COLUMNS, ATTACK_CONDITIONS, ATTACK_FILES, CURVE_COLUMNS, Study,
                      assemble_study, attack_run_table, check_grid, curve_frame, fetch,
                      load_study, read_table, run_table, search_runs, user_cache_root)
from .render import (attack_figure, fmt_ci, fmt_num, fmt_pm, log_report, make_figures,
                     markdown, md_table, versions_lines, write_report)
from .statistics import (ATTACK_STATS, Tables, attack_matrix, attack_summary, bootstrap_ci,
                         compute_tables, improvement, improvement_interval, improvement_samples,
                         iqm_interval, learning_curve, named_rng, resample_seeds, score_matrix)

#: What other modules use: loading (``load_study``, ``read_table``, ``fetch``, ...), the
#: statistics (``bootstrap_ci``, ``named_rng``, ``resample_seeds``, ...) and the formatting
#: (``fmt_num``, ``fmt_ci``, ``fmt_pm``, ``md_table``) that the claims share with the report.
__all__ = [
    "ALGO_LABELS", "ALGO_ORDER", "ALL_CONFIG_COLUMNS", "ATTACK_COLUMNS", "ATTACK_CONDITIONS",
    "ATTACK_FILES", "ATTACK_STATS", "CURVE_COLUMNS", "CURVE_METRIC", "DEFAULT_EXPERIMENT",
    "ENV_ORDER", "REFERENCE", "Study", "Tables",
    "algo_label", "assemble_study", "attack_figure", "attack_matrix", "attack_metrics",
    "attack_run_table", "attack_stamp", "attack_summary", "bootstrap_ci", "check_grid",
    "compute_tables", "config_label", "curve_frame", "fetch", "fmt_ci", "fmt_num", "fmt_pm",
    "improvement", "improvement_interval", "improvement_samples", "iqm_interval",
    "learning_curve", "load_study", "log_report", "make_figures", "markdown", "md_table",
    "named_rng", "ordered", "read_table", "resample_seeds",
    "run_table", "score_matrix", "search_runs", "user_cache_root", "versions_lines",
    "write_report",
]
