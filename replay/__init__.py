"""Replay and audit of recorded runs: readers, verify, shadow, resimulate, sweep, audit.

Replay calls the same compiled kernel as the live loop (``mrac_telemetry.kernel``); it
never re-implements a monitor.

    from replay import load, verify, shadow, resimulate
    log = load("sample_logs/seed/run.mcap")          # or a seed CSV, or an .rrd
    verify(log).reproduced                            # True: every decision bit-identical
    shadow(log, log.config.with_overrides({"supervisor.dwell_time": 20.0})).diff

Modules: ``run_log`` (the RunLog model), ``log_blocks`` (a log file as column blocks, not held whole),
``streaming_counterfactual`` (shadow and resimulate chunk by chunk), ``loader`` (load any log by suffix),
``seed_csv_reader`` and ``seed_csv_reconstruction`` (the seed lesson's CSV), ``engine``
(verify, shadow, resimulate), ``decisions`` (decision diff), ``identify`` (plant fit for
model-based resimulation), ``runner`` (kernel drivers), ``sweep`` (threshold search),
``cli`` (the replay and sweep subcommands, plugged into ``mrac-telemetry``).
"""

_EXPORTS = {
    "load": "loader",
    "RunLog": "run_log",
    "iter_column_blocks": "log_blocks",
    "shadow_mcap_streaming": "streaming_counterfactual",
    "resimulate_mcap_streaming": "streaming_counterfactual",
    "read_seed_csv": "seed_csv_reader",
    "verify": "engine",
    "shadow": "engine",
    "resimulate": "engine",
    "run_sweep": "sweep",
    "load_grid": "sweep",
}


def __getattr__(name):  # lazy: `import replay` stays cheap for the CLI
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module 'replay' has no attribute {name!r}")
