# One-command setup and test. `make test` is what the README and CI run.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
STAMP  := $(VENV)/.installed

.PHONY: setup test bench demo clean-venv

setup: $(STAMP)

# torch first, pinned, so pip takes the CPU wheel and never resolves a CUDA build for it.
$(STAMP): pyproject.toml Makefile scripts/check_system.sh
	bash scripts/check_system.sh
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -e '.[test]'
	touch $(STAMP)

# ruff first (pyproject.toml [tool.ruff]: line length 120, import order, unused imports), then every test.
test: setup
	$(VENV)/bin/ruff check .
	$(PY) -m pytest

# Every bench script writes results/bench/<name>.md (machine, versions, command). Run on a quiet machine:
# other work inflates every number. small_gicp (bench/icp.py, --icp small_gicp) is a main dependency now.
BENCH_STAMP := $(VENV)/.installed-bench
$(BENCH_STAMP): $(STAMP)
	$(PIP) install -q -e '.[test,bench]'
	touch $(BENCH_STAMP)

bench: $(BENCH_STAMP)
	$(PY) bench/points_in_boxes.py
	$(PY) bench/inference.py
	$(PY) bench/training_step.py
	$(PY) bench/inference_scaling.py
	$(PY) bench/icp.py
	$(PY) bench/icp_outliers.py
	$(PY) bench/kernels.py
	$(PY) bench/mmd.py
	$(PY) bench/harness_stages.py
	$(PY) bench/sim_realism.py
	$(PY) bench/scan_to_model.py --pairs 200

# Registration (labelled boxes, then the label-free detector stand-in) and completeness on the simulated
# drive sim_00 (made in the simulation cache on first use, no dataset needed) with the shipped weights; then
# the two verdict sentences (line 3 of each summary.md) and where the rest is. Into runs/demo/, a folder of
# the user's own: the committed results/sim_00 is remade only by scripts/regenerate_results.sh.
DEMO ?= runs/demo
demo: setup
	$(VENV)/bin/harness registration --seq sim_00 --quiet --out $(DEMO)/sim_00/registration
	$(VENV)/bin/harness registration --seq sim_00 --box-source detected --quiet --out $(DEMO)/sim_00/registration-detected
	$(VENV)/bin/harness completeness --seq sim_00 --quiet --out $(DEMO)/sim_00/completeness
	@echo
	@echo "== In labelled boxes (the paper's protocol; the label carries the pose):"
	@sed -n 3p $(DEMO)/sim_00/registration/summary.md
	@echo
	@echo "== In detected boxes (label-free):"
	@sed -n 3p $(DEMO)/sim_00/registration-detected/summary.md
	@echo
	@echo "The rest: $(DEMO)/sim_00/registration/summary.md, $(DEMO)/sim_00/registration-detected/summary.md,"
	@echo "$(DEMO)/sim_00/completeness/summary.md (pairs.csv beside each)."

clean-venv:
	rm -rf $(VENV)
