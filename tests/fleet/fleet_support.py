"""Shared by the fleet tests: a real Dask scheduler + workers on loopback, cheap campaigns, row comparison."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd

from mrac_telemetry.cli import main as cli_main

CHEAP_SCENARIOS = "nominal,plant-change,weak-excitation,unmodeled-dynamics,bias,delay"
CHEAP_SEEDS = 8  # 6 scenarios x 8 seeds = 48 logs, + 2 damaged copies = 50


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_cli(*argv: str) -> int:
    return cli_main(list(argv))


def damage_copies(source_run: Path, into: Path) -> list[Path]:
    """Two damaged logs: a copy cut in half (the reader recovers a prefix) and one with its magic overwritten."""
    into.mkdir(parents=True, exist_ok=True)
    data = (source_run / "run.mcap").read_bytes()
    truncated = into / "damaged-truncated" / "run.mcap"
    header = into / "damaged-header" / "run.mcap"
    for p in (truncated, header):
        p.parent.mkdir(parents=True, exist_ok=True)
    truncated.write_bytes(data[: len(data) // 2])
    header.write_bytes(b"NOTMCAP!" + data[8:])
    return [truncated, header]


class DaskCluster:
    """``python -m distributed.cli.dask_scheduler`` and N ``dask_worker`` processes (1 thread, no nanny)."""

    def __init__(self, workers: int = 2):
        self.port = free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        env = dict(os.environ)
        self.env = env
        self.scheduler = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "distributed.cli.dask_scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                str(self.port),
                "--no-dashboard",
            ],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        self.workers = []
        try:
            self._wait_port()
            for i in range(workers):
                self.workers.append(
                    subprocess.Popen(
                        [
                            sys.executable,
                            "-m",
                            "distributed.cli.dask_worker",
                            self.address,
                            "--nthreads",
                            "1",
                            "--no-nanny",
                            "--no-dashboard",
                            "--name",
                            f"w{i}",
                            "--host",
                            "127.0.0.1",
                        ],
                        env=env,
                        stdout=subprocess.DEVNULL,
                        stderr=subprocess.DEVNULL,
                    )
                )
            self.wait_for_workers(workers)
        except BaseException:
            self.close()
            raise

    def _wait_port(self, timeout: float = 60.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=1):
                    return
            except OSError:
                time.sleep(0.2)
        raise RuntimeError(f"the Dask scheduler did not listen on {self.address} within {timeout} s")

    def wait_for_workers(self, n: int, timeout: float = 120.0) -> None:
        from distributed import Client

        with Client(self.address, timeout="30s") as client:
            client.wait_for_workers(n, timeout=timeout)

    def kill_worker(self, i: int) -> None:
        self.workers[i].send_signal(signal.SIGKILL)
        self.workers[i].wait(timeout=30)

    def close(self) -> None:
        for p in self.workers + [self.scheduler]:
            if p.poll() is None:
                p.terminate()
        for p in self.workers + [self.scheduler]:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=20)


def table(results: Path, name: str) -> pd.DataFrame:
    """A results table sorted into a canonical row order, the output-location column dropped."""
    from replay.fleet.dataset import read_table

    frame = read_table(results, name)
    order = [c for c in ("run_id", "index", "t_start", "label", "scan_score_on") if c in frame.columns]
    frame = frame.drop(columns=[c for c in ("reports",) if c in frame.columns])
    return frame.sort_values(order).reset_index(drop=True)[sorted(frame.columns)]


def copy_tree(src: Path, dst: Path) -> None:
    shutil.copytree(src, dst)
