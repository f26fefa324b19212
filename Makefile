# mammoth: every paper table is one make target. `make install && make test` on a fresh clone.
PY      ?= .venv/bin/python
PIP     ?= .venv/bin/pip
SCALE   ?= smoke
export MUJOCO_GL ?= egl
export PYTHONHASHSEED ?= 0

.PHONY: install test test-fast bench demo lint clean table1 table2 table3 table4 tables claims

install: .venv/.installed

.venv/.installed: pyproject.toml
	python3 -m venv .venv
	$(PIP) install -q --upgrade pip
	# The CPU-usable torch/torchvision pair that installs from this machine's disk (see README).
	$(PIP) install -q torch==2.14.1 torchvision==0.29.1
	$(PIP) install -q -e '.[dev]'
	touch $@

test: install
	$(PY) -m pytest -n 2 --dist loadgroup tests

test-fast: install
	$(PY) -m pytest -n 2 -m "not slow" tests

bench: install
	$(PY) benchmarks/run.py

# Paper tables: train what each needs (reusing finished runs), drive it in closed loop, write report/$(SCALE)/.
# SCALE=smoke (default; minutes on 2 CPU cores, same code path) or SCALE=paper (20 epochs, batch 100, GPU).
table1 table2 table3 table4: install
	$(PY) -m mammoth.evaluation.tables $@ --scale $(SCALE)

tables: install
	$(PY) -m mammoth.evaluation.tables table1 table2 table3 table4 --scale $(SCALE)

# The paper's claims (a)-(d) with 95% intervals and hold / does not hold / undecided verdicts: trains mammoth,
# nomad, concat_fusion, mammoth_no_heuristic (reusing finished runs), evaluates what the claims compare plus
# the references, writes report/$(SCALE)/index.md and claims.json. Meant for SCALE=cpu (hours on 2 cores).
claims: install
	$(PY) -m mammoth.evaluation.claims --scale $(SCALE)

# The main job on a fresh machine: embedded simulator data -> train MAMMOTH -> closed loop day and night -> report.
demo: install
	$(PY) -m mammoth.evaluation.demo

lint: install
	$(PY) -m ruff check src tests benchmarks

clean:
	rm -rf outputs multirun .pytest_cache
