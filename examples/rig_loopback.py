"""A test rig in two processes on one machine, recorded, then replayed and audited.

    python examples/rig_loopback.py --seconds 20 --out runs/rig

The plant process simulates the true plant with the kernel's own plant step
(:func:`mrac_telemetry.kernel.plant.measure` and :func:`~mrac_telemetry.kernel.plant.advance`:
forward Euler at dt, as in the seed; ``--plant unmodeled`` adds an actuator and a sensor pole)
and injects a sensor bias at ``--bias-at``. The controller process (this one) runs
:class:`mrac_telemetry.step_api.StepController` at 1 kHz on the monotonic clock and records
every step to ``run.mcap`` and ``run.rrd``; at ``--stall-at`` its writer is blocked for 2 s
(a stalled disk). The two exchange y and u over UDP on 127.0.0.1:

* the controller is the clock. Cycle k starts at t0 + k dt (sleep, then spin on
  ``perf_counter_ns`` for the last stretch); it takes the newest y the plant has sent (or
  holds the last one and counts a miss when y_k has not arrived), steps, and sends u_k;
* the plant answers each u_k with y_{k+1} (one step of its own dynamics, in rig time
  k dt); a lost u is a held u (the plant catches up to the step the next u names).

``elapsed`` passed to the step is the previous cycle's response time, from its scheduled
start to its u sent: above ``monitor.overrun_budget * dt`` the cycle missed its deadline
(the next cycle's start) and the sample is flagged as an overrun. Each cycle's start and end
times go into ``rig_timing.npz`` beside the log, the rig's counters and timing figures into
``rig.json``. Where the OS allows, the paced loop's thread and the plant's run at SCHED_FIFO
(the recorder's writer thread keeps the normal policy; ``--normal-priority`` asks for
nothing). After the run the log goes through ``replay verify``, ``replay resimulate``
(model-based: a rig log holds no true plant state) and ``audit``, whose summaries are
printed. Exit 0 when every step ran, no event was lost and the log verifies REPRODUCED (when
a full ring dropped samples, through every gap: the kernel journalled the dropped steps'
inputs, and verify must name each gap); 1 otherwise; 2 on bad arguments; 130 on Ctrl-C (the
plant process is ended either way).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from mrac_telemetry.kernel._jit import jit  # the kernel's one compilation policy
from mrac_telemetry.kernel.plant import advance, measure

RATE_HZ = 1000
STALL_SECONDS = 2.0
SPIN_NS = 100_000  # the last stretch before a cycle start is spun, not slept (sleep overshoots)
RIG_NICENESS = -10  # both processes ask for a higher CPU share than the machine's other work
RT_PRIORITY = 10  # SCHED_FIFO priority of the paced loop's thread (and the plant's), where allowed
HANDSHAKE_S = 180.0  # the plant process's first start compiles its plant step (tens of seconds)
SILENCE_S = 5.0  # the plant gives up after this long without a packet from the controller
POLL_EVERY = 256  # cycles between checks that the plant process is alive
NOISE_SIGMA = 0.025  # the seed's measurement noise
DISTURBANCE = (0.12, 2.3)  # the seed's plant disturbance: 0.12 sin(2.3 t)
UNMODELED_TAUS = (0.08, 0.03)  # actuator and sensor poles of --plant unmodeled (s)

# one datagram each way: step k, value (y or u), flags
WIRE = struct.Struct("<qdq")
HELLO, STOP = 1, 2


class RigError(RuntimeError):
    """The rig could not run or its log did not check out; the message says which and why."""


class UsageError(RigError):
    """An argument is out of range (exit 2)."""


def udp_socket() -> socket.socket:
    """A datagram socket on 127.0.0.1 whose buffer holds a second of traffic (a descheduled reader loses none)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)  # capped by net.core.rmem_max
    sock.bind(("127.0.0.1", 0))
    return sock


def prepare_realtime() -> dict:
    """Where the OS allows: a higher scheduling priority and a 1 us timer slack (sleep wakes on time).

    Returns what was granted; without permission the rig runs at normal priority and says so.
    """
    granted = {"niceness": None, "timer_slack_ns": None}
    try:
        os.setpriority(os.PRIO_PROCESS, 0, RIG_NICENESS)
        granted["niceness"] = os.getpriority(os.PRIO_PROCESS, 0)
    except (OSError, AttributeError):
        pass
    if sys.platform == "linux":
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(29, 1000, 0, 0, 0) == 0:  # PR_SET_TIMERSLACK, ns
            granted["timer_slack_ns"] = 1000
    return granted


class RealtimeThread:
    """The calling thread (only: a recorder's writer thread keeps its own policy) at SCHED_FIFO
    while inside, where the OS allows; ``granted`` says whether it was.

    On a machine shared with other work the loop's timing is otherwise the machine's load. Only
    the paced loop runs at this priority: it sleeps most of each period, and the work after it
    (verify, audit) runs at the normal policy again.
    """

    granted = False

    def __enter__(self):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(RT_PRIORITY))  # 0: this thread (Linux)
            self.granted = True
        except (AttributeError, OSError):
            self.granted = False
        return self

    def __exit__(self, *exc):
        if self.granted:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        return False


# ----------------------------------------------------------------------------- plant process


@jit
def plant_measure(pp, ps, ex, bias, noise, disturbance):
    """The kernel's measurement of step k, its exogenous inputs set first (one-element arrays)."""
    e = ex[0]
    e["bias"] = bias
    e["noise"] = noise
    e["disturbance"] = disturbance
    return measure(pp[0], ps[0], e)


@jit
def plant_advance(pp, ps, ex, u):
    """The kernel's plant step under u (forward Euler at dt, the actuator pole first)."""
    advance(pp[0], ps[0], u, ex[0])


class Plant:
    """The simulated true plant in rig time: y_k for step k, then x advanced by u_k."""

    def __init__(self, cfg, opts):
        from mrac_telemetry.kernel.layout import build_plant
        from mrac_telemetry.record_layout import EXO_DTYPE

        taus = UNMODELED_TAUS if opts.plant == "unmodeled" else (0.0, 0.0)
        self.pp, self.ps = build_plant(cfg, *taus)
        self.ex = np.zeros(1, EXO_DTYPE)
        self.ex[0]["a_p"] = cfg.plant.a_p
        self.ex[0]["b_p"] = cfg.plant.b_p
        self.ex[0]["u_limit"] = math.inf
        self.dt = cfg.dt
        self.bias_step = round(opts.bias_at / cfg.dt)
        self.bias = opts.bias
        self.noise = np.random.default_rng(opts.seed)

    def measure(self, k: int) -> float:
        t = k * self.dt
        bias = self.bias if k >= self.bias_step else 0.0
        disturbance = DISTURBANCE[0] * math.sin(DISTURBANCE[1] * t)
        return plant_measure(self.pp, self.ps, self.ex, bias, NOISE_SIGMA * self.noise.standard_normal(), disturbance)

    def advance(self, u: float) -> None:
        plant_advance(self.pp, self.ps, self.ex, u)


def _catch_up(plant: Plant, k: int, seq: int, u: float, counts: dict) -> int:
    """u_k .. u_{seq-1} never came: the plant runs those steps on the last u it had."""
    while k < seq:
        plant.advance(u)
        k += 1
        plant.measure(k)
        counts["u_held"] += 1
    return k


def plant_main(opts) -> int:
    """The plant process: answer every u_k with y_{k+1} until the controller says stop."""
    cfg = rig_config(opts)
    if not opts.normal_priority:
        prepare_realtime()
    plant = Plant(cfg, opts)
    counts = {"u_received": 0, "u_lost_simulated": 0, "u_held": 0, "u_stale": 0, "y_lost_simulated": 0}
    sock = udp_socket()
    sock.connect(("127.0.0.1", opts.plant_of))
    sock.settimeout(HANDSHAKE_S)  # the controller may still be starting its own step
    sock.send(WIRE.pack(0, plant.measure(0), HELLO))  # y_0, and the plant's address
    with RealtimeThread() if not opts.normal_priority else contextlib.nullcontext():
        return _serve(plant, sock, opts, counts)


def _serve(plant: Plant, sock: socket.socket, opts, counts: dict) -> int:
    """Answer every u_k with y_{k+1} until the controller's stop; print the counters."""
    loss = np.random.default_rng([opts.seed, 1])
    buf = bytearray(WIRE.size)
    k, u = 0, 0.0
    while True:
        try:
            sock.recv_into(buf)
        except TimeoutError:
            print(json.dumps({"error": f"no packet from the controller for {sock.gettimeout():g} s", **counts}))
            return 1
        except ConnectionRefusedError:
            print(json.dumps({"error": "the controller's socket is closed", **counts}))
            return 1
        sock.settimeout(SILENCE_S)
        seq, value, flags = WIRE.unpack(buf)
        if flags & STOP:  # seq: the steps the controller ran; the last u may have been lost
            k = _catch_up(plant, k, seq, u, counts)
            break
        if loss.random() < opts.loss:
            counts["u_lost_simulated"] += 1
            continue
        if seq < k:
            counts["u_stale"] += 1
            continue
        counts["u_received"] += 1
        k = _catch_up(plant, k, seq, u, counts)
        u = value
        plant.advance(u)
        k += 1
        y = plant.measure(k)
        if loss.random() < opts.loss:
            counts["y_lost_simulated"] += 1
            continue
        sock.send(WIRE.pack(k, y, 0))
    print(json.dumps({"steps": k, **counts}), flush=True)
    return 0


# ----------------------------------------------------------------------------- controller process


class Pacer:
    """Cycle starts at t0 + k * period on the monotonic clock: sleep, then spin the last stretch.

    A late cycle does not move the ones after it: the rig's time is k * dt, so the loop
    catches up (a cycle that starts after its successor's start time runs at once).
    """

    def __init__(self, period_ns: int, spin_ns: int = SPIN_NS):
        self.period_ns = period_ns
        self.spin_ns = spin_ns
        self.t0 = 0

    def start(self) -> None:
        self.t0 = time.perf_counter_ns() + self.period_ns

    def wait(self, k: int) -> int:
        """Wait for cycle k's start; return that start (scheduled, ns)."""
        due = self.t0 + k * self.period_ns
        ahead = due - time.perf_counter_ns()
        if ahead > self.spin_ns:
            time.sleep((ahead - self.spin_ns) * 1e-9)
        while time.perf_counter_ns() < due:
            pass
        return due


class Timing:
    """Each cycle's actual start and end, in ns after the first scheduled start."""

    def __init__(self, steps: int, period_ns: int):
        self.period_ns = period_ns
        self.start = np.zeros(steps, np.int64)
        self.end = np.zeros(steps, np.int64)

    def periods(self) -> np.ndarray:
        """Start to start of consecutive cycles (ns): cycle k's value is start[k] - start[k-1]."""
        return np.diff(self.start)

    def responses(self) -> np.ndarray:
        """Scheduled start to u sent (ns): what the next step receives as ``elapsed``."""
        return self.end - np.arange(len(self.end), dtype=np.int64) * self.period_ns

    def window(self, first: int, last: int) -> dict:
        """Cycle-time figures of cycles first..last-1 (us)."""
        first = max(first, 1)
        periods = self.periods()[first - 1 : last - 1] / 1e3
        responses = self.responses()[first:last] / 1e3
        if len(periods) == 0:
            return {"cycles": 0}
        return {
            "cycles": len(periods),
            "period_p50_us": float(np.percentile(periods, 50)),
            "period_p99_us": float(np.percentile(periods, 99)),
            "period_max_us": float(periods.max()),
            "max_deviation_us": float(np.abs(periods - self.period_ns / 1e3).max()),
            "response_p99_us": float(np.percentile(responses, 99)),
            "response_max_us": float(responses.max()),
            "overruns": int((responses > self.period_ns / 1e3).sum()),
        }

    def save(self, path: Path) -> None:
        np.savez(path, start_ns=self.start, end_ns=self.end, period_ns=self.period_ns)


def open_controller(cfg, opts):
    """The step, recording into ``--out`` (the writer stalled at ``--stall-at``) unless ``--no-record``."""
    from mrac_telemetry.scenarios import Label
    from mrac_telemetry.step_api import StepController

    if opts.no_record:
        return StepController(cfg)
    try:
        from mrac_telemetry.telemetry.rig import WriterStall
    except ImportError:
        raise RigError(
            "this mrac_telemetry's StepController cannot record (no mrac_telemetry.telemetry.rig); the recording "
            "step API (StepController(cfg, record_to=DIR)) is needed, or run with --no-record"
        ) from None
    stall = 0.0 if opts.no_stall else WriterStall(STALL_SECONDS, at_step=round(opts.stall_at * RATE_HZ))
    # the fault this rig injects is known: the audit judges the decisions against it
    labels = (Label(opts.bias_at, opts.seconds, "sensor_bias", "intervene"),) if opts.bias else ()
    return StepController(cfg, record_to=opts.out, rrd=True, stall_writer=stall, force=opts.force, labels=labels)


class PlantLink:
    """The controller's UDP socket and the plant process behind it."""

    def __init__(self, opts):
        self.sock = udp_socket()
        argv = [sys.executable, str(Path(__file__).resolve()), "--plant-of", str(self.sock.getsockname()[1])]
        argv += plant_arguments(opts)
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, text=True)
        self.buf = bytearray(WIRE.size)
        self.y0 = math.nan

    def handshake(self) -> None:
        """Wait for the plant's y_0 (its first start compiles the plant step)."""
        self.sock.settimeout(1.0)
        deadline = time.monotonic() + HANDSHAKE_S
        while True:
            try:
                _, address = self.sock.recvfrom_into(self.buf)
                break
            except TimeoutError:
                if self.proc.poll() is not None:
                    raise RigError(f"the plant process exited before it started: {self.exit_reason()}") from None
                if time.monotonic() > deadline:
                    raise RigError(f"the plant process did not start within {HANDSHAKE_S:g} s") from None
        seq, self.y0, flags = WIRE.unpack(self.buf)
        if seq != 0 or not flags & HELLO:
            raise RigError(f"the plant's first packet is not its y_0 (step {seq}, flags {flags})")
        self.sock.connect(address)
        self.sock.setblocking(False)

    def finish(self, steps: int) -> dict:
        """Tell the plant to stop after ``steps`` steps, and its counters (or why it failed)."""
        for _ in range(5):  # a datagram may be lost; the plant also stops on its own after SILENCE_S
            with contextlib.suppress(OSError):
                self.sock.send(WIRE.pack(steps, 0.0, STOP))
        try:
            out, _ = self.proc.communicate(timeout=SILENCE_S + 5.0)
        except subprocess.TimeoutExpired:
            self.kill()
            raise RigError("the plant process did not stop; it was killed") from None
        lines = out.strip().splitlines()
        counts = json.loads(lines[-1]) if lines else {}
        if self.proc.returncode != 0:
            raise RigError(f"the plant process failed (exit {self.proc.returncode}): {counts.get('error', out)}")
        return counts

    def exit_reason(self) -> str:
        """The ended plant process's exit code and its own last word."""
        out = self.proc.stdout.read() if self.proc.stdout else ""
        lines = out.strip().splitlines()
        with contextlib.suppress(ValueError, IndexError):
            return f"exit {self.proc.returncode}, {json.loads(lines[-1])['error']}"
        return f"exit {self.proc.returncode}"

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.sock.close()


def control_loop(ctl, link: PlantLink, steps: int, timing: Timing) -> dict:
    """Run the paced loop for ``steps`` cycles; return its counters."""
    from mrac_telemetry.scenarios import seed_reference

    dt = ctl.cfg.dt
    pacer = Pacer(timing.period_ns)
    sock, buf, unpack, pack = link.sock, link.buf, WIRE.unpack, WIRE.pack
    step, clock = ctl.step, time.perf_counter_ns
    y, y_step, misses, elapsed = link.y0, 0, 0, 0.0
    pacer.start()
    t0 = pacer.t0
    for k in range(steps):
        due = pacer.wait(k)
        begun = clock()
        while True:  # the newest y that has arrived
            try:
                sock.recv_into(buf)
            except BlockingIOError:
                break
            except ConnectionRefusedError:
                raise RigError(f"the plant process is gone at step {k}") from None
            seq, value, _ = unpack(buf)
            if seq > y_step:
                y_step, y = seq, value
        if y_step != k:
            misses += 1  # y_k has not arrived: the last y is held
        u = step(y, seed_reference(k * dt), elapsed)
        sock.send(pack(k, u, 0))
        done = clock()
        timing.start[k] = begun - t0
        timing.end[k] = done - t0
        elapsed = (done - due) * 1e-9
        if k % POLL_EVERY == 0 and link.proc.poll() is not None:
            raise RigError(f"the plant process exited at step {k}: {link.exit_reason()}")
    return {"steps": steps, "y_missed": misses}


# ----------------------------------------------------------------------------- after the run


def _cli_json(argv: list[str]) -> tuple[int, dict | None, str]:
    """Run one mrac-telemetry command in this process; (exit code, its JSON, its stderr)."""
    from mrac_telemetry.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse
            code = exc.code if isinstance(exc.code, int) else 2
    try:
        data = json.loads(out.getvalue())
    except ValueError:
        data = None
    return code, data, err.getvalue().strip()


def check_log(out: Path) -> dict:
    """replay verify, replay resimulate and audit on the rig log: their summaries."""
    checks = {}
    code, data, err = _cli_json(["replay", "verify", str(out), "--json"])
    checks["verify"] = {"exit": code, "status": (data or {}).get("status"), "error": err if data is None else None}
    if data is not None:
        checks["verify"].update(
            steps_checked=data["steps_checked"],
            steps_recorded=data["steps_recorded"],
            reset_steps=data["reset_steps"],
            notes=data["notes"],
        )
    code, data, err = _cli_json(["replay", "resimulate", str(out), "--json"])
    checks["resimulate"] = {"exit": code, "error": err if data is None else None}
    if data is not None:
        fit = data.get("fit") or {}
        checks["resimulate"].update(
            method=data["method"], r_squared=fit.get("r_squared"), reset_steps=data["reset_steps"]
        )
    code, data, err = _cli_json(["audit", str(out), "--out", str(out / "audit"), "--json"])
    checks["audit"] = {"exit": code, "error": err if data is None else None}
    if data is not None:
        report = data["reports"][0]
        checks["audit"].update({key: report[key] for key in ("decisions", "counts", "missed_faults", "damage")})
        checks["audit"]["dir"] = report["dir"]
    return checks


def summarize(opts, loop: dict, plant: dict, timing: Timing, recorder) -> dict:
    """Everything the run measured, in one JSON-able dict."""
    dt = 1.0 / RATE_HZ
    steps = loop["steps"]
    stall_first = round(opts.stall_at / dt)
    stall_last = min(steps, stall_first + round(STALL_SECONDS / dt))
    before_first = max(1, stall_first - (stall_last - stall_first))
    return {
        "seconds": opts.seconds,
        "steps": steps,
        "bias": {"at": opts.bias_at, "size": opts.bias},
        "stall": None if opts.no_stall or opts.no_record else {"at": opts.stall_at, "seconds": STALL_SECONDS},
        "windows": {"stall": [stall_first, stall_last], "before": [before_first, stall_first]},
        "controller": loop,
        "plant": plant,
        "timing": {
            "all": timing.window(1, steps),
            "stall_window": timing.window(stall_first, stall_last),
            "before_stall_window": timing.window(before_first, stall_first),
        },
        "recorder": recorder,
    }


def print_summary(summary: dict) -> None:
    t, c, p = summary["timing"], summary["controller"], summary["plant"]
    whole = t["all"]
    print(
        f"rig: {summary['steps']} cycles at {RATE_HZ} Hz; cycle p50 {whole['period_p50_us']:.1f} us, "
        f"p99 {whole['period_p99_us']:.1f} us, max deviation from the period {whole['max_deviation_us']:.0f} us; "
        f"{whole['overruns']} overrun(s) (response > period)"
    )
    for name in ("before_stall_window", "stall_window"):
        w = t[name]
        if w["cycles"]:
            print(
                f"  {name.replace('_', ' ')}: p99 {w['period_p99_us']:.1f} us, max deviation "
                f"{w['max_deviation_us']:.0f} us, response p99 {w['response_p99_us']:.1f} us"
            )
    print(
        f"UDP: {c['y_missed']} cycle(s) without a fresh y (last y held); plant: {p.get('u_held', 0)} step(s) on a "
        f"held u, {p.get('u_stale', 0)} stale u, simulated losses u {p.get('u_lost_simulated', 0)} / "
        f"y {p.get('y_lost_simulated', 0)}"
    )
    if summary["recorder"] is not None:
        rec = summary["recorder"]
        print(f"{rec['text']}; the writer stalled {rec['writer_stalled_seconds']:.2f} s")
    checks = summary.get("checks") or {}
    if "verify" in checks:
        v = checks["verify"]
        print(
            f"replay verify: {v['status'] or v['error']} ({v.get('steps_checked')} of {v.get('steps_recorded')} steps)"
        )
        for note in v.get("notes") or []:
            print(f"  note: {note}")
    if "resimulate" in checks:
        r = checks["resimulate"]
        r2 = r.get("r_squared")
        print(
            f"replay resimulate: {r.get('method') or r['error']}; identified plant R^2 = {r2 if r2 is None else f'{r2:.4f}'}"
        )
    if "audit" in checks:
        a = checks["audit"]
        print(
            f"audit: {a.get('decisions')} decision(s) {a.get('counts')}; {a.get('damage') or a['error']} -> {a.get('dir')}"
        )


# ----------------------------------------------------------------------------- command line


def rig_config(opts):
    """The recommended config at the rig's rate, with each --set applied."""
    from mrac_telemetry.config import load_config, parse_override

    cfg = load_config(opts.config).with_overrides({"dt": 1.0 / RATE_HZ})
    if opts.overrides:
        cfg = cfg.with_overrides(dict(parse_override(text) for text in opts.overrides))
    if abs(cfg.dt * RATE_HZ - 1.0) > 1e-12:
        raise UsageError(f"dt must stay 1/{RATE_HZ} s (the rig's period); got dt = {cfg.dt}")
    return cfg


def plant_arguments(opts) -> list[str]:
    argv = ["--seconds", repr(opts.seconds), "--bias-at", repr(opts.bias_at), "--bias", repr(opts.bias)]
    argv += ["--normal-priority"] if opts.normal_priority else []
    argv += ["--plant", opts.plant, "--seed", str(opts.seed), "--loss", repr(opts.loss), "--config", opts.config]
    for text in opts.overrides:
        argv += ["--set", text]
    return argv


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rig_loopback.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=10.0, help="rig time to run (s; default 10)")
    p.add_argument("--out", type=Path, default=Path("runs/rig"), help="folder of the rig log (default runs/rig)")
    p.add_argument("--bias-at", type=float, default=4.0, help="rig time of the sensor bias onset (s; default 4)")
    p.add_argument("--bias", type=float, default=0.5, help="sensor bias size (default 0.5, the seed's)")
    p.add_argument("--stall-at", type=float, default=4.5, help="rig time the writer stalls for 2 s (default 4.5)")
    p.add_argument("--no-stall", action="store_true", help="no writer stall")
    p.add_argument("--no-record", action="store_true", help="run the loop without recording (timing only)")
    p.add_argument("--force", action="store_true", help="replace a run already in --out")
    p.add_argument("--no-checks", action="store_true", help="record only: no verify, resimulate or audit after")
    p.add_argument("--normal-priority", action="store_true", help="do not ask for a higher priority")
    p.add_argument("--plant", choices=("seed", "unmodeled"), default="seed", help="the seed's plant, or with poles")
    p.add_argument("--loss", type=float, default=0.0, help="fraction of datagrams the plant drops (simulated loss)")
    p.add_argument("--seed", type=int, default=4, help="noise seed (default 4)")
    p.add_argument("--config", default="recommended", help="config name or TOML file (dt is set to 1 ms)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--plant-of", type=int, default=None, help=argparse.SUPPRESS)  # the plant process's own flag
    return p


def validate(opts) -> None:
    if not (opts.seconds > 0 and math.isfinite(opts.seconds)):
        raise UsageError(f"--seconds must be positive (got {opts.seconds})")
    if not 0.0 <= opts.loss < 1.0:
        raise UsageError(f"--loss must be in [0, 1) (got {opts.loss})")
    if (
        opts.plant_of is None
        and not opts.no_stall
        and not opts.no_record
        and opts.stall_at + STALL_SECONDS > opts.seconds
    ):
        raise UsageError(f"--stall-at {opts.stall_at:g} + the {STALL_SECONDS:g} s stall must end within --seconds")


def _recorder_summary(summary) -> dict | None:
    """The recording's RigSummary (samples written and dropped, gaps, events, writer stall) as a dict."""
    if summary is None:
        return None
    import attrs

    return {**attrs.asdict(summary), "out_dir": str(summary.out_dir), "text": summary.text()}


def run_rig(opts) -> dict:
    """Record the rig run into ``opts.out``; the summary (checks included)."""
    cfg = rig_config(opts)
    granted = None if opts.normal_priority else prepare_realtime()
    steps = round(opts.seconds * RATE_HZ)
    timing = Timing(steps, round(cfg.dt * 1e9))
    clock = [("start", time.perf_counter())]
    ctl = open_controller(cfg, opts)  # compiled before the plant starts: a signal then meets a running rig
    try:
        link = PlantLink(opts)
    except BaseException as exc:
        ctl.close(exc)
        raise
    try:
        ended_by = None
        try:
            link.handshake()
            clock.append(("startup", time.perf_counter()))
            with RealtimeThread() if granted is not None else contextlib.nullcontext() as realtime:
                loop = control_loop(ctl, link, steps, timing)
            if granted is not None:
                granted["sched_fifo"] = realtime.granted
            clock.append(("loop", time.perf_counter()))
            plant = link.finish(steps)  # before the recording closes: the plant stops on its own when left waiting
        except BaseException as exc:
            ended_by = exc
            raise
        finally:
            recorder = _recorder_summary(ctl.close(ended_by)) if not opts.no_record else None
            clock.append(("close", time.perf_counter()))
    finally:
        link.kill()
    opts.out.mkdir(parents=True, exist_ok=True)
    timing.save(opts.out / "rig_timing.npz")
    summary = summarize(opts, loop, plant, timing, recorder)
    summary["priority"] = granted
    summary["checks"] = {} if (opts.no_record or opts.no_checks) else check_log(opts.out)
    clock.append(("checks", time.perf_counter()))
    summary["wall_seconds"] = {name: round(t - clock[i][1], 3) for i, (name, t) in enumerate(clock[1:])}
    (opts.out / "rig.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    return summary


def failures(summary: dict, opts) -> list[str]:
    """What keeps the run from counting as a success."""
    found = []
    if summary["plant"].get("steps") != summary["steps"]:
        found.append(f"the plant ran {summary['plant'].get('steps')} steps, the controller {summary['steps']}")
    rec = summary["recorder"]
    if rec is not None and rec["events_lost"]:
        found.append(f"the recording lost {rec['events_lost']} event(s)")
    if summary["checks"]:
        v = summary["checks"]["verify"]
        # a full ring drops samples (the step never waits); the kernel journals those steps' inputs,
        # so verify re-derives them and must still say REPRODUCED, naming every gap it bridged
        if v["status"] != "reproduced":
            found.append(f"replay verify: {v['status'] or v['error']} (expected REPRODUCED)")
        else:
            unnamed = [
                (first, n)
                for first, n in rec["gaps"]
                if not any(f"gap at step {first}, length {n}" in x for x in v["notes"])
            ]
            if unnamed:
                found.append(f"replay verify does not state the gaps {unnamed}: {v['notes']}")
        for name in ("resimulate", "audit"):
            if summary["checks"][name]["exit"] != 0:
                found.append(f"{name} exited {summary['checks'][name]['exit']}: {summary['checks'][name]['error']}")
    return found


def _terminate(signum, frame):
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("CI", "1")  # Rerun: no analytics
    from mrac_telemetry.errors import MracTelemetryError

    opts = build_parser().parse_args(argv)
    try:
        validate(opts)
        if opts.plant_of is not None:
            return plant_main(opts)
        signal.signal(signal.SIGTERM, _terminate)
        summary = run_rig(opts)
    except KeyboardInterrupt:
        if opts.plant_of is None:
            print("rig_loopback: interrupted; the plant process was ended", file=sys.stderr)
        return 130
    except (UsageError, MracTelemetryError) as exc:
        print(f"rig_loopback: error: {exc}", file=sys.stderr)
        return 2
    except RigError as exc:
        print(f"rig_loopback: error: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(summary, indent=2, default=str)) if opts.json else print_summary(summary)
    found = failures(summary, opts)
    for text in found:
        print(f"rig_loopback: FAILED: {text}", file=sys.stderr)
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
