# loopgel: the two commands of the README.
#   make demo   set up, then run the main job (the default cross-check, writing its report)
#   make test   set up, then run the test suite; then the FEM tests on the dolfinx 0.11 stack
#               (.venv312, scripts/setup_dolfinx011.sh), skipped with a note without Python 3.12
PY := .venv/bin/python
PY312 := .venv312/bin/python
export PYTHONHASHSEED := 0
export OMPI_ALLOW_RUN_AS_ROOT := 1
export OMPI_ALLOW_RUN_AS_ROOT_CONFIRM := 1
export OMPI_MCA_rmaps_base_oversubscribe := 1

.PHONY: setup demo test test-fem011 lint bench

setup:
	@bash scripts/setup.sh

demo: setup
	$(PY) -m loopgel curves all --out out/curves
	$(PY) -m loopgel compare --out out/compare

test: setup
	$(PY) -m pytest -q
	@$(MAKE) --no-print-directory test-fem011

# The FEM on dolfinx 0.11 (PyPI wheel dolfinx-solver-real, Python 3.12, its own MPICH).
# The set-up script exits 10 when there is no Python 3.12: a note, not a failure.
test-fem011:
	@rc=0; bash scripts/setup_dolfinx011.sh || rc=$$?; \
	if [ $$rc -eq 10 ]; then \
	  echo "make test: NOTE: no Python 3.12 here; the FEM tests on dolfinx 0.11 were skipped"; \
	elif [ $$rc -ne 0 ]; then \
	  echo "make test: setting up the dolfinx 0.11 stack failed (exit $$rc)" >&2; exit $$rc; \
	else \
	  $(PY312) -m pytest -q -m fem tests/test_fem.py tests/test_fem_qkernel.py; \
	fi

lint: setup
	.venv/bin/ruff check .

bench: setup
	$(PY) bench/glsm_bench.py
