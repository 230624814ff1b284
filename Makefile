# `make train` / `make test` set everything up in .venv (created if missing) and run.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
# the exact versions every install uses (requirements/lock.txt says how to refresh it)
LOCK   := requirements/lock.txt
# uv installs into .venv (pip compiles bytecode at install, and so must uv: imports read it)
UV     := $(PY) -m uv pip install -q --python $(PY) --compile-bytecode -c $(LOCK)
PYTEST_ARGS ?= --durations=25
# pytest-xdist workers: one per core (the tests train single-threaded: OMP_NUM_THREADS=1 caps
# torch_threads=auto, since two threads per worker on busy cores stall; a tiny study is shared
# by the workers: tests/conftest.py); 0 runs the suite in this process
PYTEST_WORKERS ?= logical
PYTEST := RL_WARNINGS=0 OMP_NUM_THREADS=1 $(PY) -m pytest -q -n $(PYTEST_WORKERS) --dist worksteal

.PHONY: setup lock train test test-fast bench notebook ui clean

# re-installs when pyproject.toml or the lock changes
$(STAMP): pyproject.toml $(LOCK)
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q -c $(LOCK) --upgrade pip
	$(PY) -m pip install -q -c $(LOCK) uv
	# torch first, pinned to the machines' local CPU build, so no multi-GB CUDA wheel is pulled:
	# uv from pip's find-links only (10 s), else pip itself (30 s), which looks there too
	UV_FIND_LINKS="$$PIP_FIND_LINKS" $(UV) --no-index --no-deps torch==2.13.0 2>/dev/null || \
		$(PY) -m pip install -q -c $(LOCK) torch==2.13.0
	# the rest through uv (parallel downloads and bytecode compilation: 40 s where pip took
	# 115 s on a 2-core machine), pip where uv cannot reach the registry; the same pins
	$(UV) -e ".[test]" || $(PY) -m pip install -q -c $(LOCK) -e ".[test]"
	# the Ray launcher plugin without its pins (it asks for cloudpickle<3; MLflow has 3.x,
	# which works): ray itself comes with the test extra, and the tests launch through it
	$(UV) --no-deps "hydra-ray-launcher==1.2.2" || \
		$(PY) -m pip install -q -c $(LOCK) --no-deps "hydra-ray-launcher==1.2.2"
	# headless rendering (recipes/watch.py, tests/test_watch.py): MuJoCo's EGL back end on
	# Mesa's libEGL, installed where it is missing and make runs as root (containers, CI)
	ldconfig -p | grep -q libEGL_mesa || [ "$$(id -u)" != 0 ] || { apt-get update -qq && \
		DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri >/dev/null; }
	touch $(STAMP)

# Rewrites the lock from what .venv has now (its header comments kept); torch loses its
# local tag (+cpu) so the line matches the CPU build and the PyPI wheel alike.
lock: $(STAMP)
	{ sed -n '/^#/p;/^[^#]/q' $(LOCK); \
	  $(VENV)/bin/pip freeze --all --exclude-editable | sed -E 's/^(torch==[^+]*)\+.*/\1/'; \
	} > $(LOCK).new && mv $(LOCK).new $(LOCK)
	touch $(STAMP)  # .venv is what the lock now says

setup: $(STAMP)

# The main job: MMDDPG on Reacher, paper defaults (100k steps), logged to mlflow.db.
train: $(STAMP)
	$(PY) recipes/train.py env=reacher algo=mmddpg seed=0

# everything, the slow tests too (what CI runs: .ci/run)
test: $(STAMP)
	$(PYTEST) $(PYTEST_ARGS)

# everyday work: all but the tests marked slow (learning runs, long statistics)
test-fast: $(STAMP)
	$(PYTEST) -m "not slow" $(PYTEST_ARGS)

# speed benches (docs/evaluation.md, docs/speed.md); the training bench compares with SB3
bench: $(STAMP)
	$(PY) bench/evaluate_speed.py
	$(PY) -m pip install -q -c $(LOCK) -e ".[bench]"
	$(PY) bench/train_speed.py
	$(PY) bench/seeds_speed.py

# The study notebook (notebooks/study_report.ipynb) in JupyterLab, loopback only.
notebook: $(STAMP)
	$(PY) -m pip install -q -e ".[notebook]"
	$(VENV)/bin/jupyter lab --ip=127.0.0.1 --notebook-dir=notebooks \
		$(if $(filter 0,$(shell id -u)),--allow-root)  # containers often run as root

# MLflow UI on the project's store, loopback only.
# Light on 2 cores: one uvicorn worker (MLflow's default is 4) and no job runner (its huey
# consumers serve GenAI jobs this project never starts). The views of the runs are printed first.
ui: $(STAMP)
	-$(PY) -m mmddpg_rl.ui sqlite:///$(CURDIR)/mlflow.db
	MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false $(VENV)/bin/mlflow ui \
		--backend-store-uri sqlite:///$(CURDIR)/mlflow.db --host 127.0.0.1 --port 5000 --workers 1

clean:
	rm -rf outputs multirun checkpoints mlartifacts mlflow.db
