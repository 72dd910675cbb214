"""Say on stderr when the kernel compiles (the first run after an install, or after a kernel change).

numba compiles a kernel entry point the first time it is called with new argument types,
unless its on-disk cache already holds it (``kernel/_jit.py`` names the cache folder).
That takes tens of seconds and is silent. numba's event API reports a compilation as it
starts (``numba:compile``, raised only on a cache miss: a cache hit raises nothing), so
the notice costs nothing on a warm start and cannot be wrong about whether a compile
happens.

:func:`enable` installs the listener once per process; the first compile prints
``compiling the kernel (first run only, about N s)...``; :func:`compile_seconds` is the
time spent compiling so far, and :func:`summary` the closing line.
"""

from __future__ import annotations

import sys
import threading
import time

#: Cold compile time of the kernel's entry points on a 2-core machine (measured with
#: bench/bench_startup.py and the numba event API; see the module doc): the estimate the notice
#: gives. Each of them compiles the whole controller step into itself (the seed run: 6-7 s of CPU
#: for simulate_block and the step's pieces; more wall time on a loaded machine). Other cached
#: functions (the MCAP decoder, about 1 s) compile silently; their time still counts in
#: compile_seconds().
LOOP_ESTIMATE_S = 8
SWEEP_ESTIMATE_S = 45  # the sweep's parallel entry points together
ESTIMATE_S = {
    "simulate_block": LOOP_ESTIMATE_S,
    "replay_block": LOOP_ESTIMATE_S,
    "forced_replay_block": LOOP_ESTIMATE_S,
    "external_step": LOOP_ESTIMATE_S,
    **{
        name: SWEEP_ESTIMATE_S
        for name in (
            "sweep_block",
            "shared_blocks",
            "regroup",
            "canonical_keys",
            "block_bases",
            "advance_group",
            "block_members",
            "advance_unit",
            "form_units",
            "prepare_block",
            "finish_block",
            "row_hashes",
            "canonical_rows",
            "drain_decisions",
        )
    },
}

_lock = threading.Lock()
_state = {
    "installed": False,
    "announced": False,
    "summarized": False,
    "depth": 0,
    "started": 0.0,
    "seconds": 0.0,
    "stream": None,
}


def _cached(dispatcher) -> bool:
    """True for a function numba keeps on disk (the kernel's ``cache=True``): a wrapper compiled
    in every process (an uncached jitclass method, a test's own loop) is not a first-run compile."""
    return type(getattr(dispatcher, "_cache", None)).__name__ not in ("NullCache", "NoneType")


def _listener_class():
    from numba.core import event

    class CompileNotice(event.Listener):
        # only compiles of cached functions count; nested ones (a caller compiles its callees) once
        def on_start(self, ev):
            if not _cached(ev.data["dispatcher"]):
                return
            with _lock:
                if _state["depth"] == 0:
                    _state["started"] = time.perf_counter()
                    name = ev.data["dispatcher"].py_func.__name__
                    if not _state["announced"] and name in ESTIMATE_S:
                        _state["announced"] = True
                        about = ESTIMATE_S[name]
                        stream = _state["stream"] or sys.stderr
                        print(
                            f"mrac-telemetry: compiling the kernel (first run only, about {about} s)...",
                            file=stream,
                            flush=True,
                        )
                _state["depth"] += 1

        def on_end(self, ev):
            if not _cached(ev.data["dispatcher"]):
                return
            with _lock:
                _state["depth"] -= 1
                if _state["depth"] == 0:
                    _state["seconds"] += time.perf_counter() - _state["started"]

    return CompileNotice


def enable(stream=None) -> None:
    """Announce the first kernel compilation of this process on ``stream`` (default: stderr)."""
    with _lock:
        _state["stream"] = stream
        if _state["installed"]:
            return
        _state["installed"] = True
    from numba.core import event

    event.register("numba:compile", _listener_class()())


def compile_seconds() -> float:
    """Seconds this process has spent compiling kernel functions since :func:`enable`."""
    return _state["seconds"]


def summary() -> str | None:
    """The closing line after a compile, once (None when nothing compiled or it was said already)."""
    if not _state["announced"] or _state.get("summarized"):
        return None
    _state["summarized"] = True
    from .kernel._jit import KERNEL_CACHE_DIR

    return (
        f"mrac-telemetry: the kernel compiled in {compile_seconds():.1f} s; later runs load it from "
        f"the cache in {KERNEL_CACHE_DIR}"
    )
