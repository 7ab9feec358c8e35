"""The C kernels' compile-and-load layer (fem_morph/jit.py): a kernel compiled, cached and
called; a compiler error reported with its message; arguments of the wrong type refused."""
import numpy as np
import pytest

from fem_morph import jit

CDEF = "void axpy(int64_t n, double a, const double *x, double *y);"
SRC = """#include <stdint.h>
void axpy(int64_t n, double a, const double *x, double *y)
{ for (int64_t i = 0; i < n; ++i) y[i] += a * x[i]; }
"""


def test_a_kernel_is_compiled_cached_and_called(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    ffi, lib = jit.load("axpy_test", CDEF, SRC)
    (so,) = (tmp_path / "fem_morph").glob("axpy_test_*.so")
    assert jit.load("axpy_test", CDEF, SRC)[1] is lib  # loaded once per process
    x, y = np.arange(5.0), np.ones(5)
    lib.axpy(5, 2.0, jit.ptr(ffi, x, "double"), jit.ptr(ffi, y, "double"))
    assert np.array_equal(y, 1 + 2 * np.arange(5.0))
    with pytest.raises(ValueError, match="C-contiguous array of double"):
        jit.ptr(ffi, np.arange(5), "double")  # int64 where double is declared
    with pytest.raises(ValueError, match="not contiguous"):
        jit.ptr(ffi, np.arange(10.0)[::2], "double")


def test_a_compiler_error_is_reported(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    with pytest.raises(jit.KernelCompileError, match="axpy_broken"):
        jit.load("axpy_broken", CDEF, SRC.replace("y[i] +=", "y[i] +=="))
    assert not list((tmp_path / "fem_morph").glob("*.so"))  # nothing half-written is kept
