"""The first-run compile notice on stderr (issue 14): said on a cache miss, silent on a cache hit."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""
    import sys
    import numba
    from mrac_telemetry import compile_notice

    compile_notice.enable()

    @numba.njit(cache={cache})
    def {name}(x):
        return x + 1

    {name}(1)
    print(compile_notice.summary() or "no summary", file=sys.stderr)
""")


def run_script(tmp_path, cache: bool, name: str = "simulate_block") -> str:
    path = tmp_path / "probe.py"
    path.write_text(SCRIPT.format(cache=cache, name=name))
    env_cache = {"NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    import os

    proc = subprocess.run(
        [sys.executable, str(path)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={**os.environ, **env_cache},
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stderr


@pytest.fixture
def first_and_second(tmp_path):
    return run_script(tmp_path, cache=True), run_script(tmp_path, cache=True)


def test_first_compile_is_announced(first_and_second):
    """A cache miss prints the notice with the entry point's estimate, then the closing line."""
    first, _ = first_and_second
    lines = first.splitlines()
    assert lines[0] == "mrac-telemetry: compiling the kernel (first run only, about 8 s)..."
    assert lines[1].startswith("mrac-telemetry: the kernel compiled in ")


def test_cache_hit_is_silent(first_and_second):
    """The second process loads the function from the cache and says nothing."""
    _, second = first_and_second
    assert second.strip() == "no summary"


def test_uncached_wrapper_is_not_a_first_run_compile(tmp_path):
    """A function compiled in every process (no disk cache) is not announced as a first run."""
    assert run_script(tmp_path, cache=False).strip() == "no summary"


def test_small_helper_compile_is_not_announced(tmp_path):
    """A cached function that is not a kernel entry point (the MCAP decoder, ~1 s) compiles silently."""
    assert run_script(tmp_path, cache=True, name="_decode").strip() == "no summary"


def test_sweep_bar_appears_after_the_first_block():
    """The sweep's bar is made on the first block's update, starting at that block's count."""
    from replay.sweep import _BarAfterFirstBlock

    made = []

    class Bar:
        def __init__(self, initial):
            made.append(initial)
            self.n = initial

        def update(self, n):
            self.n += n

        def close(self):
            pass

    bar = _BarAfterFirstBlock(Bar)
    assert made == []
    bar.update(2048)
    bar.update(100)
    assert made == [2048] and bar._bar.n == 2148
