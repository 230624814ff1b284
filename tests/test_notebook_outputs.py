"""The study notebook is committed with its outputs (issue 33): a visitor sees the published
study's report, figures and claims without running it. The outputs are those of the
published bundle, small, free of errors and of this machine's paths."""

from __future__ import annotations

import json

import nbformat

from conftest import ROOT

PATH = ROOT / "notebooks" / "study_report.ipynb"


def _verdicts(claims_markdown: str) -> list[tuple[str, str]]:
    """``(claim, verdict)`` of each row of the claims' summary table."""
    summary = claims_markdown[claims_markdown.index("## Summary"):].split("\n## ")[0]
    rows = [r.split("|") for r in summary.splitlines() if r.startswith("| ")]
    out = [(r[1].strip(), r[3].strip()) for r in rows if "**" in r[3]]
    assert len(out) >= 7, summary  # C1-C4 and A at least
    return out


def test_the_notebook_is_committed_with_small_outputs_of_the_published_study():
    assert PATH.stat().st_size < 600_000  # the figures downscaled and quantised, not ~1 MB
    nb = nbformat.read(PATH, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.get("execution_count") for c in code), "run every cell before committing"
    outputs = [o for c in code for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    printed = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert printed.startswith("bundle results/paper, 2000 bootstrap replicates")
    assert "Warning" not in printed and "IProgress" not in printed
    assert sum("image/png" in o.get("data", {}) for o in outputs) == len(
        list((ROOT / "results" / "paper").glob("*.png")))  # every published figure
    text = "".join(str(o.get("data", {}).get("text/markdown", "")) for o in outputs)
    head = "# The paper's claims, checked: study `paper`"
    assert head in text
    # the verdicts as published (results/paper/CLAIMS.md): the committed outputs are not stale
    published = (ROOT / "results" / "paper" / "CLAIMS.md").read_text()
    assert _verdicts(text[text.index(head):]) == _verdicts(published), \
        "stale outputs: run .venv/bin/python notebooks/execute.py"
    assert "/work/" not in json.dumps(nb) and "/tmp/" not in json.dumps(nb)


def test_executing_the_notebook_without_ipywidgets_is_refused_before_any_work():
    """notebooks/execute.py rewrites the committed notebook: in an environment without the
    notebook extra its outputs would carry tqdm's warning, so it stops first, in one line."""
    import subprocess
    import sys

    before = PATH.read_bytes()
    hide = ("import importlib.util as u; f = u.find_spec; "
            "u.find_spec = lambda n, *a: None if n == 'ipywidgets' else f(n, *a); "
            f"import runpy; runpy.run_path({str(ROOT / 'notebooks' / 'execute.py')!r}, "
            "run_name='__main__')")
    proc = subprocess.run([sys.executable, "-c", hide], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 1 and "ipywidgets is not installed" in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert PATH.read_bytes() == before
