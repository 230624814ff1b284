"""Run the study notebook top to bottom in place, as it is committed: on the published
bundle (results/paper), its report files in outputs/study_report/.

`.venv/bin/python notebooks/execute.py` after the published results change
(tests/test_notebook_outputs.py says when the committed outputs are stale), in a venv with
the notebook extra (`make notebook` installs it; without ipywidgets it stops first)."""

import os
from pathlib import Path

import nbformat
from nbclient import NotebookClient

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

if __name__ == "__main__":
    import importlib.util
    import sys

    if importlib.util.find_spec("ipywidgets") is None:
        # without it tqdm (and Ray, where installed) print warnings into the committed
        # outputs, which tests/test_notebook_outputs.py refuses
        sys.exit("error: ipywidgets is not installed, so the committed outputs would carry "
                 "tqdm's 'IProgress not found' warning: pip install -e '.[notebook]' "
                 "(what `make notebook` installs), then run this again")
    for name in ("MMDDPG_BUNDLE", "MMDDPG_TRACKING_URI", "MMDDPG_STUDY",
                 "MMDDPG_BOOTSTRAP_REPS"):
        os.environ.pop(name, None)  # the published study, at the published replicates
    os.environ["MMDDPG_REPORT_DIR"] = str(ROOT / "outputs" / "study_report")
    os.environ["RL_WARNINGS"] = "0"
    path = HERE / "study_report.ipynb"
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, kernel_name="python3", timeout=1200,
                   resources={"metadata": {"path": str(HERE)}}).execute()
    nbformat.write(nb, path)
    print(f"{path.relative_to(ROOT)}: executed, {path.stat().st_size // 1000} kB")
