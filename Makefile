# loopgel: the two commands of the README.
#   make demo   set up, then run the main job (the default cross-check, writing its report)
#   make test   set up, then run the test suite
PY := .venv/bin/python
export PYTHONHASHSEED := 0
export OMPI_ALLOW_RUN_AS_ROOT := 1
export OMPI_ALLOW_RUN_AS_ROOT_CONFIRM := 1
export OMPI_MCA_rmaps_base_oversubscribe := 1

.PHONY: setup demo test lint bench

setup:
	@bash scripts/setup.sh

demo: setup
	$(PY) -m loopgel curves all --out out/curves

test: setup
	$(PY) -m pytest -q

lint: setup
	.venv/bin/ruff check .

bench: setup
	$(PY) bench/glsm_bench.py
