"""The published files regenerate byte for byte from the committed bundle: results/paper's
report (results.md, its tables and figures) and CLAIMS.md, results/rarl_tasks' report and
CLAIMS.md (SB3's reference too), and results/calibration's report. A refactoring of the report, the claims or the bundle reader that moves a single
byte of what they print fails here (issue 34), and so does a dependency that changes a
figure or a bootstrap (issue 32's lock)."""

from __future__ import annotations

import os

import pandas as pd
import pytest

from conftest import ROOT

pytestmark = pytest.mark.slow  # ~45 s: every bootstrap of the report and the claims


def _differ(made, published_dir) -> list[str]:
    return [p.name for p in made if p.read_bytes() != (published_dir / p.name).read_bytes()]


def test_the_paper_report_and_claims_regenerate_byte_for_byte(tmp_path, monkeypatch,
                                                              paper_claims):
    from mmddpg_rl.bundle import load_bundle
    from mmddpg_rl.claims import markdown
    from mmddpg_rl.report import write_report

    monkeypatch.chdir(ROOT)  # the files print the bundle's path as given: results/paper
    paper = ROOT / "results" / "paper"
    made = write_report(load_bundle(os.path.relpath(paper)), tmp_path / "paper")
    assert len(made) > 10
    assert _differ(made, paper) == []
    # what recipes/claims.py writes (claims.write_claims) from the claims checked once
    # for the test run (conftest.paper_claims)
    claims = tmp_path / "CLAIMS.md"
    claims.write_text(markdown(paper_claims) + "\n")
    assert claims.read_bytes() == (paper / "CLAIMS.md").read_bytes()


def test_the_rarl_task_report_regenerates_byte_for_byte(tmp_path, monkeypatch):
    """Issue 31's study, published piece by piece: its report is the bundle's as it stands
    (a piece added without its report regenerated fails here)."""
    from mmddpg_rl.bundle import load_bundle
    from mmddpg_rl.report import write_report

    monkeypatch.chdir(ROOT)
    rarl = ROOT / "results" / "rarl_tasks"
    made = write_report(load_bundle(os.path.relpath(rarl)), tmp_path / "rarl")
    assert {p.name for p in made} == {p.name for p in rarl.iterdir()
                                      if p.suffix in (".md", ".csv", ".png", ".svg")
                                      and p.name.startswith(("results", "learning_",
                                                             "disturbance_", "mismatch_",
                                                             "mass_friction_", "attack_",
                                                             "worst_"))}
    assert _differ(made, rarl) == []


def test_the_rarl_task_claims_regenerate_byte_for_byte(tmp_path, monkeypatch):
    """Issue 31's verdicts: CLAIMS.md is what ``recipes/claims.py bundle=results/rarl_tasks``
    writes from the committed bundle, at the published bootstrap (20,000 replicates, seed 0)."""
    from mmddpg_rl.claims import write_claims

    monkeypatch.chdir(ROOT)  # the file prints the bundle's path as given
    made = write_claims(os.path.relpath(ROOT / "results" / "rarl_tasks"),
                        tmp_path / "CLAIMS.md")
    assert made.read_bytes() == (ROOT / "results" / "rarl_tasks" / "CLAIMS.md").read_bytes()


def test_the_rarl_task_sb3_reference_regenerates_byte_for_byte(tmp_path):
    """sb3_reference.md and its figures from the committed CSV and the bundled runs' own
    reference episodes (no SB3 run: the recipe's steps=[report])."""
    from mmddpg_rl.sb3_reference import write_reference_report

    rarl = ROOT / "results" / "rarl_tasks"
    made = write_reference_report(rarl, tmp_path / "sb3")
    assert {p.name for p in made} == {p.name for p in rarl.iterdir()
                                      if p.name.startswith("sb3_reference")
                                      and p.suffix in (".md", ".png", ".svg")}
    assert _differ(made, rarl) == []


def test_the_calibration_report_regenerates_byte_for_byte(tmp_path, monkeypatch):
    from mmddpg_rl.calibration import write_calibration_report

    monkeypatch.chdir(ROOT)
    cal = ROOT / "results" / "calibration"
    made = write_calibration_report(pd.read_csv(cal / "calibration.csv"), tmp_path / "cal",
                                    "calibration")
    assert made and _differ(made, cal) == []
