"""Where the compiled kernel is cached (issue 14): in the user's cache, named by the package
folder and not by the install path, so a reinstall elsewhere loads it instead of compiling."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

PROBE = textwrap.dedent("""
    from mrac_telemetry.kernel._jit import jit

    @jit
    def probe(x):
        return x + 1
""")

CALL = "from mrac_telemetry import _cache_probe as m; m.probe(1); print(sum(m.probe.stats.cache_hits.values()))"


def test_project_function_caches_under_its_package_folder():
    """A kernel function's cache folder is KERNEL_CACHE_DIR / mrac_telemetry.kernel."""
    from mrac_telemetry.kernel import controller
    from mrac_telemetry.kernel._jit import KERNEL_CACHE_DIR, _PackageCacheLocator

    locator = _PackageCacheLocator.from_function(controller.controller_step.py_func, controller.__file__)
    assert locator.get_cache_path() == str(Path(KERNEL_CACHE_DIR) / "mrac_telemetry.kernel")


def test_foreign_function_keeps_numba_locators(tmp_path):
    """A function outside this project's packages is left to numba's own cache locators."""
    from mrac_telemetry.kernel._jit import _PackageCacheLocator

    other = tmp_path / "other.py"
    other.write_text("def f():\n    pass\n")
    namespace: dict = {}
    exec(compile(other.read_text(), str(other), "exec"), namespace)
    assert _PackageCacheLocator.from_function(namespace["f"], str(other)) is None


def _install(target: Path) -> Path:
    """A copy of the project's packages at ``target`` with a cached probe function in it."""
    for package in ("mrac_telemetry", "replay"):
        shutil.copytree(ROOT / package, target / package, ignore=shutil.ignore_patterns("__pycache__"))
    (target / "mrac_telemetry" / "_cache_probe.py").write_text(PROBE)
    return target


def _cache_hits(install: Path, cache: Path) -> int:
    env = {**os.environ, "PYTHONPATH": str(install), "NUMBA_CACHE_DIR": str(cache)}
    proc = subprocess.run(
        [sys.executable, "-c", CALL], env=env, capture_output=True, text=True, cwd=install, timeout=300
    )
    assert proc.returncode == 0, proc.stderr
    return int(proc.stdout.split()[-1])


def test_second_install_elsewhere_loads_the_cache(tmp_path):
    """The same sources installed at another path (new mtimes) load what the first compiled."""
    cache = tmp_path / "cache"
    first = _install(tmp_path / "site-a")
    assert _cache_hits(first, cache) == 0
    second = _install(tmp_path / "site-b")
    assert _cache_hits(second, cache) == 1


def _cache_folder(install: Path, cache: Path) -> str:
    env = {**os.environ, "PYTHONPATH": str(install), "NUMBA_CACHE_DIR": str(cache)}
    code = "from mrac_telemetry.kernel._jit import KERNEL_CACHE_DIR; print(KERNEL_CACHE_DIR)"
    proc = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=install, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.split()[-1]


def test_an_edit_outside_the_kernel_moves_the_cache(tmp_path):
    """Editing a compiled helper outside kernel/ (the streamed verify's row comparison) names a new cache folder:
    its callers in other files, whose numba stamps only cover their own file, compile again."""
    install = _install(tmp_path / "site")
    before = _cache_folder(install, tmp_path / "cache")
    with (install / "replay" / "block_compare.py").open("a") as f:
        f.write("\n# an edit\n")
    assert _cache_folder(install, tmp_path / "cache") != before
