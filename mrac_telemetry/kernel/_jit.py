"""The one compilation policy for every kernel function.

No ``fastmath``: reassociation would break bit-exact replay. ``error_model='numpy'``
gives IEEE division (inf/nan) without Python-style zero checks in the hot path.
``_nrt=False``: the kernel cannot allocate at all, so "allocation-free" holds by
construction. With ``NUMBA_DISABLE_JIT=1`` the same functions run as plain Python.

Numba's on-disk cache only checks the timestamp of the file that defines a function, not
of the functions it calls in other files: a loop in ``loops.py`` would keep running an
old ``controller.py``. The cache therefore lives in a folder named by a hash of every
kernel source file and of the files whose constants the kernel compiles in
(``COMPILED_IN``: the record layouts and the ring control words).

The parallel loops (the threshold sweep) run many short parallel regions. OpenMP's default
lets a thread that reaches a region's end spin for a while before it sleeps: on a machine
whose cores are shared with other work, the spinning thread takes the CPU from the very
thread it waits for, and the sweep on two threads ran ~3x slower than on one. Passive
waiting (threads sleep at once) costs a wake-up per region, microseconds against a region's
milliseconds. It must be in the environment before numba loads its OpenMP pool (its first
parallel call); a user's own OMP_WAIT_POLICY wins.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import numba
from numba.core.registry import CPUDispatcher

# modules outside kernel/ whose constants the kernel compiles in
COMPILED_IN = ("record_layout.py", "rings.py")


def _kernel_cache_dir() -> str:
    here = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(here.glob("*.py")) + [here.parent / name for name in COMPILED_IN]:
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    name = f"kernel-{digest.hexdigest()[:16]}"
    if os.environ.get("NUMBA_CACHE_DIR"):
        return str(Path(os.environ["NUMBA_CACHE_DIR"]) / name)
    for base in (here / "__pycache__", Path.home() / ".cache" / "mrac-telemetry"):
        try:
            (base / name).mkdir(parents=True, exist_ok=True)
            if os.access(base / name, os.W_OK):
                return str(base / name)
        except OSError:
            continue  # a read-only install: try the user's cache
    return str(Path(tempfile.gettempdir()) / "mrac-telemetry" / name)


numba.config.CACHE_DIR = _kernel_cache_dir()
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

_OPTIONS = {"nogil": True, "error_model": "numpy", "_nrt": False}
jit = numba.njit(cache=True, **_OPTIONS)


class _CompiledCallersOnly(CPUDispatcher):
    """A kernel function compiled without the CPython and C wrappers (see :func:`helper_jit`).

    Calling such a function from Python would jump through a wrapper that was never built and
    crash the interpreter, so a call from Python (a test, a notebook) runs a twin compiled
    with the wrapper, once per process and uncached (numba's cache key does not tell the
    two builds apart)."""

    def __call__(self, *args, **kwargs):
        twin = self.__dict__.get("_python_twin")
        if twin is None:
            twin = self._python_twin = numba.njit(**_OPTIONS)(self.py_func)
        return twin(*args, **kwargs)


def helper_jit(func):
    """The kernel's policy for a function that only compiled code calls (the step's pieces).

    No CPython wrapper: unboxing every record and array argument is about half the compile
    time of a small function, and the seed run compiles some forty of them on a first run.
    Cached like :data:`jit`, so the next entry point to compile finds them on disk."""
    if numba.config.DISABLE_JIT:
        return func
    options = {**_OPTIONS, "no_cpython_wrapper": True, "no_cfunc_wrapper": True}
    dispatcher = _CompiledCallersOnly(py_func=func, locals={}, targetoptions=options)
    dispatcher.enable_caching()
    return dispatcher


parallel_jit = numba.njit(cache=True, nogil=True, error_model="numpy", parallel=True)
# helpers on a hot loop's every iteration: inlined into their caller at numba's level (LLVM
# does not inline a call between separately compiled functions)
inline_jit = numba.njit(nogil=True, error_model="numpy", _nrt=False, inline="always")
