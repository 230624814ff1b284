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

from .common import (ALGO_LABELS, ALGO_ORDER, ALL_CONFIG_COLUMNS, CURVE_METRIC, DEFAULT_EXPERIMENT,
                     ENV_ORDER, REFERENCE, _ordered, algo_label, config_label)
from .loading import (ATTACK_COLUMNS, ATTACK_CONDITIONS, ATTACK_FILES, CURVE_COLUMNS, Study,
                      _check_grid, _default_cache_dir, _fetch, _sha256, assemble_study,
                      attack_metrics, attack_run_table, attack_stamp, curve_frame, load_study,
                      read_table, run_table, search_runs, user_cache_root)
from .render import (_ci, _md_table, _num, _pm, attack_figure, log_report, make_figures,
                     markdown, write_report)
from .schema import ReportConfig, ReportMlflowConfig, register_report_config
from .statistics import (ATTACK_STATS, Tables, _improvement, _percentile_ci, _rng,
                         attack_matrix, attack_summary, compute_tables, improvement_interval,
                         improvement_samples,
                         iqm_interval, learning_curve, resample_seeds, score_matrix)

__all__ = [
    "ALGO_LABELS",
    "ALGO_ORDER",
    "ReportConfig",
    "Study",
    "Tables",
    "attack_summary",
    "compute_tables",
    "improvement_interval",
    "improvement_samples",
    "iqm_interval",
    "resample_seeds",
    "learning_curve",
    "load_study",
    "log_report",
    "make_figures",
    "markdown",
    "register_report_config",
    "write_report",
]
