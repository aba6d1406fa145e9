"""`make test-baseline` (docs/testing.md): the variables it sets did change the code paths, so a
pass there is a pass on a baseline x86-64 CPU.  Skipped outside that target."""

from __future__ import annotations

import ctypes
import glob
import os

import numpy as np
import pytest

pytestmark = pytest.mark.skipif(os.environ.get("LOOPGEL_BASELINE_CHECK") != "1",
                                reason="only under make test-baseline")


def test_numpy_dispatch_is_at_its_baseline():
    feats = np.core._multiarray_umath.__cpu_features__
    on = {k for k, v in feats.items() if v}
    assert not on & {"SSSE3", "SSE41", "SSE42", "AVX", "FMA3", "AVX2", "AVX512F"}, on


def test_openblas_runs_an_older_core():
    libs = glob.glob(os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs", "libopenblas*"))
    if not libs:
        pytest.skip("numpy is not linked to a bundled OpenBLAS")
    lib = ctypes.CDLL(libs[0])
    name = getattr(lib, "openblas_get_corename64_", None) or getattr(lib, "openblas_get_corename", None)
    name.restype = ctypes.c_char_p
    assert name().decode().lower() == os.environ["OPENBLAS_CORETYPE"].lower()


def test_numba_compiles_for_a_generic_cpu():
    config = pytest.importorskip("numba.core.config")
    assert config.CPU_NAME == "generic"
