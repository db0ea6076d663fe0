# Each target sets itself up: it creates .venv if missing and installs dmzoo with its extras.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.dmzoo-installed

.PHONY: install test demo benchmarks model-table reproducing-doc docs fuzz fuzz-ci

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[test,onnx,openvino,video,promptda,rosbag,realsense,viewer,docs]'
	touch $(STAMP)

install: $(STAMP)

# One pytest worker per core (pytest-xdist), each with one torch thread (tests/conftest.py), and the 25
# slowest tests listed at the end (the suite must stay well under 20 minutes on 2 cores). First
# the CPU, its bf16 support and default_precision()'s choice; the tests pin theirs (conftest.py).
test: $(STAMP)
	$(PY) -m dmzoo.precision
	$(PY) -m pytest -q -p no:cacheprovider -n auto --durations=25 tests

# make demo DEMO_ARGS="--checkpoint dm-lrn_b4.pth" shows the authors' trained weights instead of training.
DEMO_ARGS ?=
demo: $(STAMP)
	$(PY) -m dmzoo.demo --out demo_out $(DEMO_ARGS)

# Every benchmark's --quick form (tests/test_benchmarks.py): that each runs and prints its result line.
benchmarks: $(STAMP)
	$(PY) -m pytest -q -p no:cacheprovider tests/test_benchmarks.py

# The model table and the weights' licences, in the README and on the site's models page.
model-table: $(STAMP)
	$(PY) scripts/model_table.py --update README.md docs/models.md

reproducing-doc: $(STAMP)
	$(PY) scripts/reproducing_doc.py --update docs/reproducing.md

# The docs site (mkdocs.yml) into site/, with the docs extra that $(STAMP) installs: a strict
# build, which fails on any warning (a broken link or anchor, a page left out of nav, a docstring
# griffe cannot read). It builds the committed generated blocks (make model-table, make
# reproducing-doc; the tests fail when those are stale) and reads the API from src/ statically.
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(PY) -m mkdocs build --strict --site-dir site

# Coverage-guided fuzzing (atheris) of every parser of untrusted files: FUZZ_SECONDS per target,
# FUZZ_JOBS targets at once; findings go to fuzz/crashes/ (see fuzz/runner.py).
FUZZ_SECONDS ?= 60
FUZZ_JOBS ?= 1
fuzz: $(STAMP)
	$(PY) -m pip install -q -c constraints.txt -e '.[fuzz]'
	$(PY) fuzz/run_all.py --seconds $(FUZZ_SECONDS) --jobs $(FUZZ_JOBS)

# The CI pass (fuzz/run_all.py --ci): a fresh corpus from the fixtures and tests/data/fuzz/, a fixed
# -seed and -runs per target. Two runs of the same code with the same packages make the same inputs
# and report the same executions, coverage and trace per target (any FUZZ_JOBS); it exits 1 on a
# finding (input in fuzz/crashes/), which fails CI (see .ci/run).
fuzz-ci: $(STAMP)
	$(PY) -m pip install -q -c constraints.txt -e '.[fuzz]'
	$(PY) fuzz/run_all.py --ci --jobs $(FUZZ_JOBS)
