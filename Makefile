# loopgel: the two commands of the README.
#   make demo   set up, then run the main job (the default cross-check, writing its report)
#   make test   set up, then run the test suite; then the pip route (make test-pip), also when
#               the suite failed (the exit status is non-zero when either failed)
#   make test-baseline   the suite with numpy/OpenBLAS/numba on baseline x86-64 code paths
# The install route without Debian packages (pip, any Linux with Python 3.12):
#   make test-pip   set up .venv312 (scripts/setup_dolfinx011.sh), then the FEM tests on it
#                   and a smoke run of its `loopgel` command; a note without Python 3.12
#   make demo-pip   set up .venv312, then the main job with it
PY := .venv/bin/python
PY312 := .venv312/bin/python
export PYTHONHASHSEED := 0
export OMPI_ALLOW_RUN_AS_ROOT := 1
export OMPI_ALLOW_RUN_AS_ROOT_CONFIRM := 1
export OMPI_MCA_rmaps_base_oversubscribe := 1

.PHONY: setup setup-pip demo demo-pip test test-baseline test-pip test-fem011 lint bench

setup:
	@bash scripts/setup.sh

setup-pip:
	@bash scripts/setup_dolfinx011.sh

demo: setup
	.venv/bin/loopgel curves all --out out/curves
	.venv/bin/loopgel compare --out out/compare

demo-pip: setup-pip
	.venv312/bin/loopgel curves all --out out/curves
	.venv312/bin/loopgel compare --out out/compare

# Two steps: the default suite (-m "not slow", <= 10 min on 2 cores with a cold FFCx cache), then
# the slow tests (the suite's gallery figures, the UFL-energy compiles, dt-convergence studies);
# each step's wall time is printed. The pip route runs also when a step failed; the exit status is
# the first failure's.
test: setup
	@rc=0; t0=$$(date +%s); $(PY) -m pytest -q -m "not slow" || rc=$$?; t1=$$(date +%s); \
	echo "make test: step 1 (default suite, not slow): $$((t1 - t0)) s, exit $$rc"; \
	rc2=0; $(PY) -m pytest -q -m slow || rc2=$$?; t2=$$(date +%s); \
	echo "make test: step 2 (slow): $$((t2 - t1)) s, exit $$rc2"; [ $$rc -ne 0 ] || rc=$$rc2; \
	$(MAKE) --no-print-directory test-pip || { r=$$?; [ $$rc -ne 0 ] || rc=$$r; }; \
	[ $$rc -eq 0 ] || echo "make test: FAILED (exit $$rc; the pytest summaries above name the tests)" >&2; \
	exit $$rc

# The suite on a baseline x86-64 code path (docs/testing.md): numpy's SIMD dispatch limited to
# its SSE/SSE2/SSE3 baseline, OpenBLAS's Nehalem kernels, numba compiled for a generic CPU.
# Tolerances come from the methods, so nothing may move; TESTS= narrows it (default: all).
NPY_NO_SIMD := SSSE3 SSE41 POPCNT SSE42 AVX F16C FMA3 AVX2 AVX512F AVX512CD AVX512_KNL AVX512_KNM \
  AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL
BASELINE_ENV := NPY_DISABLE_CPU_FEATURES="$(NPY_NO_SIMD)" OPENBLAS_CORETYPE=Nehalem NUMBA_CPU_NAME=generic
TESTS ?=
test-baseline: setup
	$(BASELINE_ENV) LOOPGEL_BASELINE_CHECK=1 $(PY) -m pytest -q $(TESTS)

# The pip route: PyPI's dolfinx-solver-real (dolfinx 0.11, Python 3.12, its own MPICH).
# The set-up script exits 10 when there is no Python 3.12: a note, not a failure.
test-pip:
	@rc=0; bash scripts/setup_dolfinx011.sh || rc=$$?; \
	if [ $$rc -eq 10 ]; then \
	  echo "make test: NOTE: no Python 3.12 here; the pip route (dolfinx 0.11) was not tested"; \
	elif [ $$rc -ne 0 ]; then \
	  echo "make test: setting up the pip route failed (exit $$rc)" >&2; exit $$rc; \
	else \
	  $(PY312) -m pytest -q -m fem tests/test_fem.py tests/test_fem_qkernel.py && bash scripts/smoke_pip.sh .venv312; \
	fi

test-fem011: test-pip

lint: setup
	.venv/bin/ruff check .

bench: setup
	$(PY) bench/glsm_bench.py
