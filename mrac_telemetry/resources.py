"""What a run will hold in memory, checked against a budget before anything is allocated or opened.

A config can satisfy every rule of its fields and still describe a run no machine can hold:
a ring of 2**50 samples, a pre-trigger window of 1e15 s, a dt that makes a 120 s scenario
10**14 steps long. Each buffer a run keeps resident is computed here from the config (and
the scenario's step count) and compared with :data:`MEMORY_BUDGET`; the error names the
field, the rule and the value, like every other config error. Streaming to disk is not
limited by the budget: the MCAP and .rrd files may grow as large as the disk allows.
"""

from __future__ import annotations

from .errors import ConfigError
from .record_layout import EVENT_DTYPE, EXO_DTYPE, sample_dtype

# ``cfg`` is a mrac_telemetry.config.Config; not imported, as Config's validation calls check_config (a cycle)

#: Bytes of resident buffers one run may hold (rings, windows, chunk buffers).
MEMORY_BUDGET = 4 << 30
#: Bytes of sample records one run may write: a streamed run holds no per-step memory, so its
#: length is bounded by what a log may hold on disk (64 GiB: a 10 h run at 1 kHz is ~12 GiB).
LOG_BUDGET = 64 << 30
#: Above this many steps a run keeps no samples in memory: ``run --out`` streams them to the
#: sinks only, ``run`` alone prints its summary from the events and the last sample, and an
#: in-memory replay of a simulated scenario is refused (2 M samples of ~330 B are ~650 MB).
KEEP_SAMPLES_BUDGET = 2_000_000


def _size(n: float) -> str:
    for unit in ("bytes", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1024
    raise AssertionError("unreachable")


BUDGET_TEXT = f"the memory budget of {_size(MEMORY_BUDGET)} (mrac_telemetry.resources.MEMORY_BUDGET)"


def config_buffers(cfg) -> list[tuple[str, str, float]]:
    """(field, what it sizes, bytes) of every buffer whose size the config alone fixes.

    Sizes are floats: a window of 1e15 s must give a number to compare, not an allocation.
    """
    tel = cfg.telemetry
    record = sample_dtype(cfg.adaptation.dimension).itemsize
    pre = tel.pre_window / cfg.dt
    post = tel.post_window / cfg.dt
    return [
        ("telemetry.ring_capacity", f"the sample ring ({record} bytes per sample)", float(tel.ring_capacity) * record),
        (
            "telemetry.event_capacity",
            f"the event ring ({EVENT_DTYPE.itemsize} bytes per event)",
            float(tel.event_capacity) * EVENT_DTYPE.itemsize,
        ),
        # the window cutter keeps a pre-window of history; each event's message holds both windows
        ("telemetry.pre_window", f"{pre:.3g} samples of pre-trigger history at dt = {cfg.dt!r}", 2.0 * pre * record),
        ("telemetry.post_window", f"{post:.3g} samples of post-trigger window at dt = {cfg.dt!r}", 2.0 * post * record),
        # the chunk buffer, its compressed copy and the reader's decompression buffer
        ("telemetry.mcap_chunk_size", "the MCAP chunk buffers (3 per chunk)", 3.0 * tel.mcap_chunk_size),
    ]


def check_config(cfg) -> None:
    """Raise ConfigError naming the field when the config's own buffers exceed the budget."""
    buffers = config_buffers(cfg)
    for field, what, size in buffers:
        if not size <= MEMORY_BUDGET:
            got = f"{_value(cfg, field)}: {_size(size)}"
            raise ConfigError(f"{field} must keep {what} within {BUDGET_TEXT} (got {got})")
    total = sum(size for _, _, size in buffers)
    if total > MEMORY_BUDGET:
        field, what, size = max(buffers, key=lambda item: item[2])
        raise ConfigError(
            f"the telemetry buffers together must fit within {BUDGET_TEXT} (got {_size(total)}; "
            f"the largest is {field} = {_value(cfg, field)}: {what}, {_size(size)})"
        )


def bytes_per_step(cfg) -> int:
    """Bytes per planned step a log holds: one sample record and the scenario's inputs."""
    return EXO_DTYPE.itemsize + sample_dtype(cfg.adaptation.dimension).itemsize


def check_steps(cfg, duration: float, steps: float) -> None:
    """Raise ConfigError naming ``dt`` when a scenario of ``duration`` seconds has no step or too many."""
    if steps < 1:
        raise ConfigError(
            f"dt must give at least one step in the {duration!r} s scenario (got dt = {cfg.dt!r}: "
            f"{duration!r} / {cfg.dt!r} = {duration / cfg.dt:.3g} steps)"
        )
    per_step = bytes_per_step(cfg)
    limit = int(LOG_BUDGET // per_step)
    if steps > limit:
        raise ConfigError(
            f"dt must give a {duration!r} s scenario at most {limit} steps to fit the log budget of "
            f"{_size(LOG_BUDGET)} (mrac_telemetry.resources.LOG_BUDGET) at {per_step} bytes per step "
            f"(got dt = {cfg.dt!r}: {steps:.4g} steps, {_size(steps * per_step)})"
        )


def _value(cfg, dotted: str):
    section, name = dotted.split(".")
    return getattr(getattr(cfg, section), name)
