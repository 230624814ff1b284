"""Addresses of MLflow UI views of a store's runs: a run's page, an experiment's runs as
overlaid charts, a metric's curves for chosen runs.

A SQLite (or other database) store has no server of its own: its addresses are those of
``make ui``, which serves it on http://127.0.0.1:5000. An ``http(s)://`` store is its own
server. The routes are those of the UI MLflow 3.x ships (its hash router:
``#/experiments/<id>/runs/<run>``, ``#/experiments/<id>/runs?compareRunsMode=CHART``,
``#/metric?runs=[...]``).
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from urllib.parse import quote

from .config import tracking_uri

#: where ``make ui`` serves a database store (loopback only)
LOCAL_UI = "http://127.0.0.1:5000"
#: the learning curve every run logs (mmddpg_rl.tracked_run.EpisodeStats)
LEARNING_CURVE = "train/episode_cost"


def ui_base(uri: str | None = None) -> str:
    uri = tracking_uri(uri)
    if uri.startswith(("http://", "https://")):
        return uri.rstrip("/")
    return LOCAL_UI


def run_url(uri: str | None, experiment_id: str, run_id: str) -> str:
    return f"{ui_base(uri)}/#/experiments/{experiment_id}/runs/{run_id}"


def runs_chart_url(uri: str | None, experiment_id: str, search_filter: str = "") -> str:
    """The experiment's runs (those matching ``search_filter``, MLflow's search syntax) as
    charts, one curve per run on each metric's chart."""
    query = "compareRunsMode=CHART"
    if search_filter:
        query += f"&searchFilter={quote(search_filter)}"
    return f"{ui_base(uri)}/#/experiments/{experiment_id}/runs?{query}"


def metric_url(uri: str | None, experiment_id: str, run_ids: Iterable[str],
               key: str = LEARNING_CURVE) -> str:
    """One metric's curves of ``run_ids`` over env steps, on one chart."""
    runs = json.dumps(list(run_ids), separators=(",", ":"))
    keys = quote(json.dumps([key]))
    return (f"{ui_base(uri)}/#/metric?runs={quote(runs)}&metric={quote(json.dumps(key))}"
            f"&experiments={quote(json.dumps([str(experiment_id)]))}&plot_metric_keys={keys}"
            f"&plot_layout={{}}&x_axis=step&y_axis_scale=linear&line_smoothness=1"
            f"&show_point=false&deselected_curves=[]&last_linear_y_axis_range=[]")
