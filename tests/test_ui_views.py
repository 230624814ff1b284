"""The ready-made MLflow UI views `make ui` prints (issue 33), read from a real store: per
experiment and env, the runs as charts, all their learning curves, one run's curve."""

from __future__ import annotations

import json
from urllib.parse import parse_qs, unquote, urlparse

from mlflow.tracking import MlflowClient

from mmddpg_rl.ui import LOCAL_UI, metric_url, run_url, runs_chart_url, views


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
    client.create_run(exp, run_name="a parent", tags={"study": "x"})  # no env: no view
    lines = views(store)
    assert lines[0] == "bundle-x, pusher (2 runs of ddpg, mmddpg):" and len(lines) == 8
    chart = lines[5].split(": ", 1)[1]
    assert chart.startswith(f"{LOCAL_UI}/#/experiments/{exp}/runs?compareRunsMode=CHART")
    assert _query(chart)["searchFilter"] == ["tags.env = 'reacher'"]
    curves = _query(lines[6].split(": ", 1)[1])
    assert sorted(json.loads(curves["runs"][0])) == sorted(
        [ids["reacher", "mmddpg"], ids["reacher", "ddpg"]])
    assert json.loads(curves["plot_metric_keys"][0]) == ["train/episode_cost"]
    one = lines[7]
    assert one.startswith("  one run (reacher-ddpg-s0): ")
    assert json.loads(_query(one.split(": ", 1)[1])["runs"][0]) == [ids["reacher", "ddpg"]]


def test_a_server_store_is_its_own_ui():
    assert run_url("http://example.org:5000/", "3", "abc") == \
        "http://example.org:5000/#/experiments/3/runs/abc"
    assert runs_chart_url("sqlite:////x/mlflow.db", "1").startswith(LOCAL_UI)
    url = metric_url("sqlite:////x/mlflow.db", "1", ["a", "b"])
    assert unquote(url).count('"a"') == 1 and "x_axis=step" in url
