"""Addresses of MLflow UI views of a store's runs: a run's page, an experiment's runs as
charts, the learning curves of a task's algorithms (seeds folded per algorithm), a metric's
curves for chosen runs.

A SQLite (or other database) store has no server of its own: its addresses are those of
``make ui``, which serves it on http://127.0.0.1:5000. An ``http(s)://`` store is its own
server. The routes are those of the UI MLflow 3.x ships (its hash router:
``#/experiments/<id>/runs/<run>``, ``#/experiments/<id>/runs?compareRunsMode=CHART``,
``#/metric?runs=[...]``).

Two settings of that UI a project can choose, found in MLflow 3.18's own front end:

- ``workflowType=machine_learning`` in a view's query opens the classic runs view
  ("Model training") instead of the GenAI one the UI starts in; the experiment tag
  ``mlflow.experimentKind`` does not switch it (the UI's workflow switch overrides the tag).
- A *shared view* is an experiment tag ``mlflow.sharedViewState.<key>`` holding the runs
  view's state as JSON; ``viewStateShareKey=<key>`` opens it. :func:`share_views` writes
  two per task, both with the task's runs grouped by the ``algo`` tag and all shown:
  ``learning-<env>`` (each algorithm's seeds as one mean curve with its range, the chart
  search set to the learning curve) and ``runs-<env>`` (every metric, one curve per run).
  Grouping also lifts imported runs out from under their bundle's parent run, where the
  plain runs view keeps them collapsed (and its charts empty).

The Assistant panel opens once, on a browser's first visit to any MLflow UI; closed, it
stays closed (a per-browser setting of MLflow's, not the project's to choose).
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from urllib.parse import quote

from .tracking import tracking_uri
from .tracking import open_store, retry

#: where ``make ui`` serves a database store (loopback only)
LOCAL_UI = "http://127.0.0.1:5000"
#: the learning curve every run logs (mmddpg_rl.tracked_run.EpisodeStats)
LEARNING_CURVE = "train/episode_cost"
#: query that opens MLflow 3.x's classic runs view instead of its GenAI view
CLASSIC = "workflowType=machine_learning"
#: experiment tag prefix of MLflow's shared runs views (its front end's own constant)
SHARED_VIEW_TAG = "mlflow.sharedViewState."


def ui_base(uri: str | None = None) -> str:
    uri = tracking_uri(uri)
    if uri.startswith(("http://", "https://")):
        return uri.rstrip("/")
    return LOCAL_UI


def run_url(uri: str | None, experiment_id: str, run_id: str) -> str:
    return f"{ui_base(uri)}/#/experiments/{experiment_id}/runs/{run_id}?{CLASSIC}"


def runs_chart_url(uri: str | None, experiment_id: str, search_filter: str = "") -> str:
    """The experiment's runs (those matching ``search_filter``, MLflow's search syntax) as
    charts, one curve per run on each metric's chart."""
    query = f"{CLASSIC}&compareRunsMode=CHART"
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
            f"&show_point=false&deselected_curves=[]&last_linear_y_axis_range=[]&{CLASSIC}")


def view_state(env: str, *, learning: bool) -> dict:
    """The runs view's state for one task, in the keys MLflow's front end reads from a shared
    view (its search facets and its UI state): runs grouped by algo, all shown; with
    ``learning`` the chart search is the learning curve and each algorithm is one mean
    curve, without it every metric's chart has one curve per run."""
    state = {
        "searchFilter": f"tags.env = {env!r}",
        "orderByKey": "attributes.start_time", "orderByAsc": False,
        "groupBy": {"aggregateFunction": "average",
                    "groupByKeys": [{"mode": "tag", "groupByData": "algo"}]},
        "useGroupedValuesInCharts": learning, "groupsExpanded": {},
        "runsHiddenMode": "SHOW_ALL", "runsHidden": [], "runsVisibilityMap": {},
        "hideEmptyCharts": True,
    }
    if learning:
        state["chartsSearchFilter"] = LEARNING_CURVE
    return state


def share_views(client, experiment_id: str, env: str, retry=None) -> dict[str, str]:
    """Write (or refresh) the task's two shared views as experiment tags; return their share
    keys (``learning``, ``runs``). Idempotent: an env always gets the same keys and states."""
    call = retry or (lambda f, *a: f(*a))
    keys = {}
    for kind, learning in (("learning", True), ("runs", False)):
        key = keys[kind] = f"{kind}-{env}"
        value = json.dumps(view_state(env, learning=learning), sort_keys=True,
                           separators=(",", ":"))
        call(client.set_experiment_tag, experiment_id, SHARED_VIEW_TAG + key, value)
    return keys


def shared_view_url(uri: str | None, experiment_id: str, share_key: str) -> str:
    return (f"{ui_base(uri)}/#/experiments/{experiment_id}/runs?{CLASSIC}"
            f"&compareRunsMode=CHART&viewStateShareKey={quote(share_key)}")


def views(uri: str | None = None) -> list[str]:
    """Ready-made views of the store's runs, one line each: per experiment and env, every
    run's curves as charts, the algorithms' learning curves (a shared view this writes into
    the experiment's tags), and one run's learning curve."""

    client = open_store(tracking_uri(uri))
    lines = []
    for exp in retry(client.search_experiments):
        runs = retry(client.search_runs, [exp.experiment_id], "tags.env LIKE '%'",
                     max_results=5000)
        envs: dict[str, list] = {}
        for r in runs:
            envs.setdefault(r.data.tags["env"], []).append(r)
        for env, rs in sorted(envs.items()):
            algos = sorted({r.data.tags.get("algo", "?") for r in rs})
            keys = share_views(client, exp.experiment_id, env, retry)
            lines.append(f"{exp.name}, {env} ({len(rs)} runs of {', '.join(algos)}):")
            lines.append(f"  learning curves ({LEARNING_CURVE}), one per algorithm: "
                         f"{shared_view_url(uri, exp.experiment_id, keys['learning'])}")
            lines.append(f"  every metric, one curve per run: "
                         f"{shared_view_url(uri, exp.experiment_id, keys['runs'])}")
            first = min(rs, key=lambda r: (r.data.tags.get("algo", ""),
                                           int(r.data.tags.get("seed", 0) or 0)))
            lines.append(f"  one run ({first.info.run_name}): "
                         f"{metric_url(uri, exp.experiment_id, [first.info.run_id])}")
    return lines


if __name__ == "__main__":  # `make ui` prints these before it starts the server
    import sys

    found = views(sys.argv[1] if len(sys.argv) > 1 else None)
    print("\n".join(found) if found else "no runs in the store yet: train one (make train) "
          "or import the published study (recipes/bundle.py import bundle=results/paper)")
