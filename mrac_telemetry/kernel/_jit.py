"""The one compilation policy for every kernel function.

No ``fastmath``: reassociation would break bit-exact replay. ``error_model='numpy'``
gives IEEE division (inf/nan) without Python-style zero checks in the hot path.
``_nrt=False``: the kernel cannot allocate at all, so "allocation-free" holds by
construction. With ``NUMBA_DISABLE_JIT=1`` the same functions run as plain Python.

Numba's on-disk cache only checks the source of the file that defines a function, not of
the functions it calls in other files nor of the constants it compiles in from them: a loop
in ``loops.py`` would keep running an old ``controller.py``, the streamed verify an old row
comparison of ``block_compare.py``. The cache therefore lives in a folder named by a hash of
every source file of the two packages (a few ms at import; any edit recompiles, which only a
developer sees): :data:`KERNEL_CACHE_DIR`.

That folder is in the user's cache (``$XDG_CACHE_HOME`` or ``~/.cache``, then
``mrac-telemetry/numba``; under ``$NUMBA_CACHE_DIR`` when the user set it), not in the
package, and :class:`_PackageCacheLocator` names each module's cache by its place in the
package, not by the path it is installed at. With numba's content-hash source stamps, a
reinstall or a new virtual environment with the same kernel sources loads the compiled
kernel instead of compiling it again, and a read-only install caches like any other. Only
this project's functions are placed there; other numba code in the process keeps numba's
own cache locations.

The parallel loops (the reference threshold sweep, the audit's jobs) run many short parallel regions. OpenMP's default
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
import sys
import tempfile
from pathlib import Path

import numba
from numba.core import caching
from numba.core.registry import CPUDispatcher

# the packages whose functions this policy compiles (mrac_telemetry, replay)
_PACKAGES = ("mrac_telemetry", "replay")


def _kernel_digest() -> str:
    """A hash of every source file of the packages whose compiled functions share the cache (see the docstring)."""
    root = Path(__file__).resolve().parents[2]
    digest = hashlib.sha256()
    for package in _PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            digest.update(path.relative_to(root).as_posix().encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _user_cache_home() -> Path:
    """The platform's per-user cache folder (what platformdirs.user_cache_dir gives)."""
    if sys.platform == "win32":
        return Path(os.environ.get("LOCALAPPDATA") or Path.home() / "AppData" / "Local")
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches"
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        return os.access(folder, os.W_OK)
    except OSError:
        return False


def _kernel_cache_dir() -> str:
    name = f"kernel-{_kernel_digest()}"
    if os.environ.get("NUMBA_CACHE_DIR"):
        return str(Path(os.environ["NUMBA_CACHE_DIR"]) / name)
    here = Path(__file__).resolve().parent
    for base in (_user_cache_home() / "mrac-telemetry" / "numba", here / "__pycache__"):
        if _writable(base / name):
            return str(base / name)
    return str(Path(tempfile.gettempdir()) / "mrac-telemetry" / name)


KERNEL_CACHE_DIR = _kernel_cache_dir()
# the folder that holds this project's packages
_PACKAGE_ROOT = Path(__file__).resolve().parents[2]


class _PackageCacheLocator(caching._SourceFileBackedLocatorMixin, caching._CacheLocator):
    """numba's cache locator for this project's functions: ``KERNEL_CACHE_DIR`` / the module's
    package folder (``mrac_telemetry.kernel``), whatever path the package is installed at.
    The source stamp stays numba's (a content hash of the defining file)."""

    def __init__(self, py_func, py_file):
        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        folder = Path(py_file).resolve().parent.relative_to(_PACKAGE_ROOT)
        self._cache_path = str(Path(KERNEL_CACHE_DIR) / ".".join(folder.parts))

    def get_cache_path(self):
        return self._cache_path

    @classmethod
    def from_function(cls, py_func, py_file):
        try:
            place = Path(py_file).resolve().relative_to(_PACKAGE_ROOT)
        except ValueError:
            return None  # not this project's: numba's own locators
        if place.parts[0] not in _PACKAGES:
            return None
        return super().from_function(py_func, py_file)  # None when the folder is not writable


if _PackageCacheLocator not in caching.CacheImpl._locator_classes:
    caching.CacheImpl._locator_classes.insert(0, _PackageCacheLocator)
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

_OPTIONS = {"nogil": True, "error_model": "numpy", "_nrt": False}
jit = numba.njit(cache=True, **_OPTIONS)
# an entry point that Python calls for ~100 ns of work (the externally driven step) keeps the GIL:
# releasing and taking it back cost ~37 ns per call, and a thread waiting for it (the rig's writer)
# would take it at each release, the caller then waiting for it to come back
python_entry_jit = numba.njit(cache=True, **{**_OPTIONS, "nogil": False})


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
