"""The sweep grid file's format in words: one text for ``sweep --help`` and docs/sweep-grid.md.

A module of its own so that the command line can show it without importing the sweep's
compiled kernels.
"""

#: The grid file's format, as ``sweep --help`` and docs/sweep-grid.md show it.
GRID_FORMAT = """\
A grid file is TOML with exactly one of two tables:

  base = "recommended"          # optional base config: a built-in name or a TOML path
                                # (--config overrides it; without either, the logs'
                                # recorded config is the base, else seed)
  [grid]                        # full factorial: every combination of the listed values
  "supervisor.score_on" = [0.4, 0.45, 0.5]                      # a list of values
  "supervisor.persistence_time" = { start = 0.2, stop = 1.6, num = 8 }   # evenly spaced
  "supervisor.dwell_time" = { start = 2.0, stop = 10.0, step = 2.0 }     # by step
  "supervisor.reset_strategy" = ["soft", "hard"]                # words too

  [random]                      # or random search
  samples = 500                 # how many configurations
  seed = 1                      # of the sampler (default 0)
  [random.parameters]
  "supervisor.score_on" = { low = 0.4, high = 0.7 }             # uniform
  "monitor.weight_error" = { low = 0.1, high = 1.0, log = true }  # log-uniform
  "supervisor.persistence_decrement" = { low = 1, high = 4, integer = true }
  "supervisor.reset_strategy" = ["soft", "hard"]                # uniform choice

Keys are dotted config keys (list them: mrac-telemetry config --explain). Every
configuration is validated like any config; one the rules reject (score_off >= score_on,
...) is listed as skipped, not run. Scores per configuration, from each log's ground truth:
resets, justified (inside an intervene or tolerate interval), false_resets (outside them),
missed_faults (intervene intervals with no intervention), detection_delay (mean seconds
to the first intervention) and detection_delay_censored (a missed interval counts its
full length). The Pareto front minimizes false_resets and detection_delay_censored.
"""
