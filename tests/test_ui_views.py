"""The ready-made MLflow UI views `make ui` prints (issue 33), read from a real store: per
experiment and env, the algorithms' learning curves (a shared view written into the
experiment's tags), the runs as charts, one run's curve; every view in the classic runs
view, not the GenAI one.

What the UI makes of these addresses was checked in headless Chromium against MLflow
3.18.2 (`chromium --headless=new --screenshot`): the shared view opens grouped by algo with
the one learning-curve chart, imported runs included, in "Model training" mode."""

from __future__ import annotations

import json
from urllib.parse import parse_qs, unquote, urlparse

from mlflow.tracking import MlflowClient

from mmddpg_rl.ui import (CLASSIC, LOCAL_UI, SHARED_VIEW_TAG, metric_url, run_url,
                          runs_chart_url, views)


def _query(url: str) -> dict:
    return parse_qs(urlparse(url.split("#", 1)[1]).query)


def test_views_of_a_store_name_its_experiment_envs_and_runs(store):
    client = MlflowClient(tracking_uri=store)
    exp = client.create_experiment("bundle-x")
    ids = {}
    for env in ("reacher", "pusher"):
        for algo in ("mmddpg", "ddpg"):
            run = client.create_run(exp, run_name=f"{env}-{algo}-s0",
                                    tags={"env": env, "algo": algo, "seed": "0"})
            ids[env, algo] = run.info.run_id
    parent = client.create_run(exp, run_name="a parent", tags={"study": "x"})  # no env
    client.create_run(exp, run_name="reacher-ddpg-s1", tags={  # nested, as an import's runs
        "env": "reacher", "algo": "ddpg", "seed": "1",
        "mlflow.parentRunId": parent.info.run_id})
    lines = views(store)
    assert lines[0] == "bundle-x, pusher (2 runs of ddpg, mmddpg):" and len(lines) == 8
    assert lines[4] == "bundle-x, reacher (3 runs of ddpg, mmddpg):"
    learning = lines[5].split(": ", 1)[1]
    q = _query(learning)
    assert learning.startswith(f"{LOCAL_UI}/#/experiments/{exp}/runs?{CLASSIC}")
    assert q["compareRunsMode"] == ["CHART"] and q["viewStateShareKey"] == ["learning-reacher"]
    tags = client.get_experiment(exp).tags
    state = json.loads(tags[SHARED_VIEW_TAG + "learning-reacher"])
    assert state["searchFilter"] == "tags.env = 'reacher'"
    assert state["groupBy"]["groupByKeys"] == [{"mode": "tag", "groupByData": "algo"}]
    assert state["chartsSearchFilter"] == "train/episode_cost"
    assert state["runsHiddenMode"] == "SHOW_ALL"
    assert json.loads(tags[SHARED_VIEW_TAG + "learning-pusher"])["searchFilter"] == \
        "tags.env = 'pusher'"
    chart = _query(lines[6].split(": ", 1)[1])
    assert chart["viewStateShareKey"] == ["runs-reacher"] and chart["workflowType"] == [
        "machine_learning"]
    every = json.loads(tags[SHARED_VIEW_TAG + "runs-reacher"])
    assert every["searchFilter"] == "tags.env = 'reacher'" and "chartsSearchFilter" not in every
    assert every["useGroupedValuesInCharts"] is False and every["runsHiddenMode"] == "SHOW_ALL"
    one = lines[7]
    assert one.startswith("  one run (reacher-ddpg-s0): ")
    q = _query(one.split(": ", 1)[1])
    assert json.loads(q["runs"][0]) == [ids["reacher", "ddpg"]]
    assert json.loads(q["plot_metric_keys"][0]) == ["train/episode_cost"]
    assert q["workflowType"] == ["machine_learning"]
    assert views(store) == lines  # writing the views again changes nothing


def test_a_server_store_is_its_own_ui():
    assert run_url("http://example.org:5000/", "3", "abc") == \
        f"http://example.org:5000/#/experiments/3/runs/abc?{CLASSIC}"
    chart = runs_chart_url("sqlite:////x/mlflow.db", "1", "tags.env = 'hopper'")
    assert chart.startswith(f"{LOCAL_UI}/#/experiments/1/runs?{CLASSIC}&compareRunsMode=CHART")
    assert _query(chart)["searchFilter"] == ["tags.env = 'hopper'"]
    url = metric_url("sqlite:////x/mlflow.db", "1", ["a", "b"])
    assert unquote(url).count('"a"') == 1 and "x_axis=step" in url
