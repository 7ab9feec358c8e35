"""Small C kernels for loops numpy cannot batch: compiled once per source, cached, loaded.

A kernel is C source and its declarations. :func:`load` compiles the source with the C
compiler the dolfinx JIT uses (``CC``, else ``cc``; ``-O2``, no machine-specific flags, so a
cache shared between machines stays valid) into a shared library named by the source's hash
in the cache directory (``$XDG_CACHE_HOME/fem_morph``, default ``~/.cache/fem_morph``), and
opens it through cffi (ABI mode: plain C functions, arguments as pointers to numpy arrays).
Processes that find no library compile their own copy into a private file and rename it into
place (atomic), so ranks and concurrent runs need no coordination; a failed compilation
raises :class:`KernelCompileError` with the compiler's message.
"""
from __future__ import annotations

import hashlib
import os
import shlex
import subprocess
import tempfile
from pathlib import Path

import cffi
import numpy as np

FLAGS = ("-O3", "-fPIC", "-shared", "-std=c99")
_loaded: dict = {}
_CTYPES = {"double": np.dtype(np.float64), "int64_t": np.dtype(np.int64),
           "int32_t": np.dtype(np.int32), "uint8_t": np.dtype(np.uint8)}


class KernelCompileError(RuntimeError):
    """The C compiler failed on a kernel (its message attached)."""


def cache_dir() -> Path:
    """Where compiled kernels are kept."""
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(root) / "fem_morph"


def load(name: str, cdef: str, source: str):
    """The cffi library of the C ``source`` declaring ``cdef`` (compiled on first use, then
    from the cache); ``name`` labels the file. Returns ``(ffi, lib)``."""
    cc = shlex.split(os.environ.get("CC", "cc"))
    key = hashlib.sha1("\0".join([cdef, source, " ".join(cc + list(FLAGS))]).encode())
    path = cache_dir() / f"{name}_{key.hexdigest()[:16]}.so"
    if path in _loaded:
        return _loaded[path]
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=path.parent) as tmp:
            src = Path(tmp) / f"{name}.c"
            src.write_text(source)
            out = Path(tmp) / path.name
            run = subprocess.run(cc + list(FLAGS) + [str(src), "-o", str(out), "-lm"],
                                 capture_output=True, text=True)
            if run.returncode != 0:
                raise KernelCompileError(f"compiling the C kernel {name!r} with {cc[0]} failed:\n"
                                         f"{run.stderr.strip()}")
            os.replace(out, path)
    ffi = cffi.FFI()
    ffi.cdef(cdef)
    _loaded[path] = (ffi, ffi.dlopen(str(path)))
    return _loaded[path]


def ptr(ffi, a: np.ndarray, ctype: str):
    """A ``ctype *`` pointer to the C-contiguous array ``a`` (whose dtype must match). The
    pointer does not hold the array: keep ``a`` (or the array it views) referenced until the
    kernel has returned."""
    if not a.flags.c_contiguous or a.dtype != _CTYPES[ctype]:
        raise ValueError(f"a kernel argument must be a C-contiguous array of {ctype}; got "
                         f"{a.dtype}{'' if a.flags.c_contiguous else ', not contiguous'}")
    return ffi.cast(ctype + " *", a.ctypes.data)
