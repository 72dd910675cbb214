"""Configuration: validation messages, TOML round trip, hashing, overrides, CLI errors."""

from __future__ import annotations

import subprocess
import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrac_telemetry.config import BUILTIN_CONFIGS, Config, builtin, dict_to_toml, load_config, parse_override
from mrac_telemetry.errors import ConfigError, ConfigTypeError, UnknownConfigKeyError

SEED_SCORE_ON = builtin("seed").supervisor.score_on

# (toml snippet merged into the seed config, exact message)
INVALID = [
    (
        "[supervisor]\nscore_off = 0.70",
        f"supervisor.score_off must be < supervisor.score_on (got 0.7 >= {SEED_SCORE_ON!r})",
    ),
    ("[supervisor]\nscore_onn = 0.7", "unknown key 'supervisor.score_onn' (did you mean 'score_on'?)"),
    ("[superviser]\nscore_on = 0.7", "unknown key 'superviser' (did you mean 'supervisor'?)"),
    ("[supervisor]\nscore_on = 'high'", "supervisor.score_on must be a number (got str 'high')"),
    ("[supervisor]\nscore_on = true", "supervisor.score_on must be a number (got bool True)"),
    ("[adaptation]\nleakage = nan", "adaptation.leakage must be finite (got nan)"),
    ("[monitor]\nerror_scale = inf", "monitor.error_scale must be finite (got inf)"),
    ("[reference_model]\na_m = 0.5", "reference_model.a_m must be < 0 for a Hurwitz reference model (got 0.5)"),
    ("[reference_model]\na_m = 0.0", "reference_model.a_m must be < 0 for a Hurwitz reference model (got 0.0)"),
    ("[adaptation]\ngamma = [10.0, -8.0]", "adaptation.gamma[1] must be > 0 (got -8.0)"),
    (
        "[adaptation]\ngamma = [10.0, 8.0, 1.0]",
        "adaptation.gamma must have 2 entries for regressor 'state_reference' (got 3)",
    ),
    ("[adaptation]\nlower = [1.0, 0.2]", "adaptation.lower[0] must be < adaptation.upper[0] (got 1.0 >= 1.0)"),
    ("[monitor]\ngramian_time_constant = 0.0", "monitor.gramian_time_constant must be > 0 (got 0.0)"),
    ("[monitor]\nerror_time_constant = -1.0", "monitor.error_time_constant must be > 0 (got -1.0)"),
    ("dt = 0", "dt must be > 0 (got 0.0)"),
    ("[supervisor]\nreset_fraction = 1.5", "supervisor.reset_fraction must be in (0, 1) (got 1.5)"),
    ("[supervisor]\nreset_fraction = 0.0", "supervisor.reset_fraction must be in (0, 1) (got 0.0)"),
    ("[supervisor]\npersistence_release = 1.2", "supervisor.persistence_release must be in (0, 1] (got 1.2)"),
    (
        "[supervisor]\npersistence_decrement = 1.5",
        "supervisor.persistence_decrement must be an integer (got float 1.5)",
    ),
    ("[supervisor]\nmode = 'fancy'", "supervisor.mode must be one of 'seed', 'hybrid' (got 'fancy')"),
    ("[monitor]\nweight_rate = -0.2", "monitor.weight_rate must be >= 0 (got -0.2)"),
    ("[plant]\ncontrol_limit = 0.0", "plant.control_limit must be > 0 (got 0.0)"),
    ("[plant]\nb_p = -1.1", "plant.b_p must have the sign of adaptation.b_sign (got b_p = -1.1, b_sign = 1)"),
    ("[adaptation]\ndead_zone = -0.005", "adaptation.dead_zone must be >= 0 (got -0.005)"),
    (
        "[adaptation]\ntheta_safe = [2.0, 1.0]",
        "adaptation.theta_safe[0] must lie in [adaptation.lower[0], adaptation.upper[0]] = [-3.0, 1.0] (got 2.0)",
    ),
    (
        "[supervisor]\nmode = 'hybrid'\nreset_strategy = 'covariance'",
        "supervisor.reset_strategy 'covariance' needs adaptation.law = 'rls' (got 'gradient')",
    ),
    (
        "[supervisor]\nreset_strategy = 'hard'",
        "supervisor.reset_strategy must be 'soft' when supervisor.mode is 'seed' (got 'hard')",
    ),
    ("[telemetry]\nring_capacity = 1000", "telemetry.ring_capacity must be a power of two >= 1024 (got 1000)"),
    ("[adaptation]\nprojection_tolerance = 1.0", "adaptation.projection_tolerance must be in (0, 1) (got 1.0)"),
    ("[adaptation]\ngamma = 10.0", "adaptation.gamma must be a list of numbers (got float 10.0)"),
    (
        "[monitor]\nweight_error = 0.0\nweight_boundary = 0.0\nweight_rate = 0.0\nweight_saturation = 0.0\nweight_excitation = 0.0",
        "monitor weights must not all be 0 (got [0.0, 0.0, 0.0, 0.0, 0.0])",
    ),
]


def _merged(snippet: str) -> str:
    """The seed TOML with ``snippet``'s keys replacing or extending its own."""
    import tomllib

    base = builtin("seed").to_dict()
    patch = tomllib.loads(snippet)
    for key, value in patch.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            base[key].update(value)
        else:
            base[key] = value
    return dict_to_toml(base)


@pytest.mark.parametrize(("snippet", "message"), INVALID, ids=[m for _, m in INVALID])
def test_invalid_config_message(snippet, message):
    """Each invalid config is rejected with its exact message."""
    with pytest.raises(ConfigError) as info:
        Config.from_toml(_merged(snippet))
    assert str(info.value) == message


def test_invalid_table_is_large_enough():
    """The invalid-config table has at least 15 cases."""
    assert len(INVALID) >= 15


def test_errors_subclass_builtins():
    """Config errors are ValueError; type errors also TypeError; unknown keys also KeyError."""
    assert issubclass(ConfigError, ValueError)
    assert issubclass(ConfigTypeError, TypeError)
    assert issubclass(UnknownConfigKeyError, KeyError)


@pytest.mark.parametrize("name", BUILTIN_CONFIGS)
def test_builtin_round_trip(name):
    """Every built-in config survives TOML -> Config -> TOML -> Config unchanged."""
    cfg = builtin(name)
    again = Config.from_toml(cfg.to_toml())
    assert again == cfg
    assert again.to_toml() == cfg.to_toml()
    assert again.hash == cfg.hash


def test_seed_builtin_is_the_seed_constants():
    """The built-in seed config equals the defaults, which are the seed lesson's constants."""
    cfg = builtin("seed")
    assert cfg == Config()
    s = cfg.supervisor
    # The values below are the seed lesson's text, restated on purpose: this test is what pins the defaults.
    assert (s.score_on, s.score_off, s.persistence_time, s.dwell_time, s.freeze_time, s.reset_fraction) == (
        0.65,
        0.36,
        0.70,
        8.0,
        2.0,
        0.55,
    )
    assert cfg.theta_safe == ((-1.5 - -0.8) / 1.1, 1.5 / 1.1)


def test_hash_ignores_key_order():
    """Two TOML texts with the same values in different order hash the same."""
    a = Config.from_toml("[supervisor]\nscore_on = 0.7\nscore_off = 0.3\n")
    b = Config.from_toml("[supervisor]\nscore_off = 0.3\nscore_on = 0.7\n")
    assert a.hash == b.hash


def test_hash_changes_with_any_value():
    """Changing one threshold changes the hash."""
    base = builtin("seed")
    assert base.with_overrides({"supervisor.score_on": 0.66}).hash != base.hash


def test_override_parsing():
    """--set values are parsed as TOML, bare words as strings."""
    assert parse_override("supervisor.score_on=0.7") == ("supervisor.score_on", 0.7)
    assert parse_override("supervisor.mode=hybrid") == ("supervisor.mode", "hybrid")
    assert parse_override("adaptation.gamma=[1.0, 2.0]") == ("adaptation.gamma", [1.0, 2.0])


def test_override_is_validated():
    """An override goes through the same validation as a file."""
    with pytest.raises(ConfigError, match="score_off must be < supervisor.score_on"):
        builtin("seed").with_overrides({"supervisor.score_on": 0.3})


def test_load_config_missing_file(tmp_path):
    """A --config that is neither built-in nor a file names both possibilities."""
    with pytest.raises(ConfigError, match="neither a built-in"):
        load_config(tmp_path / "nope.toml")


def test_load_config_names_the_file(tmp_path):
    """Errors from a config file are prefixed with the file's path."""
    path = tmp_path / "bad.toml"
    path.write_text("[supervisor]\nscore_on = 'x'\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value) == f"{path}: supervisor.score_on must be a number (got str 'x')"


def test_load_config_bad_toml(tmp_path):
    """Malformed TOML is reported with the file name."""
    path = tmp_path / "bad.toml"
    path.write_text("[supervisor\n")
    with pytest.raises(ConfigError, match=r"bad\.toml: not valid TOML"):
        load_config(path)


@settings(max_examples=60, deadline=None)
@given(
    score_on=st.floats(0.1, 5.0),
    ratio=st.floats(0.05, 0.95),
    dwell=st.floats(0.0, 100.0),
    gamma=st.lists(st.floats(1e-6, 1e3), min_size=2, max_size=2),
)
def test_round_trip_property(score_on, ratio, dwell, gamma):
    """Any valid config round-trips exactly through TOML (floats keep every bit)."""
    cfg = builtin("seed").with_overrides(
        {
            "supervisor.score_on": score_on,
            "supervisor.score_off": score_on * ratio,
            "supervisor.dwell_time": dwell,
            "adaptation.gamma": gamma,
        }
    )
    assert Config.from_toml(cfg.to_toml()) == cfg


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["run", "--set", "supervisor.score_off=0.70"],
            f"supervisor.score_off must be < supervisor.score_on (got 0.7 >= {SEED_SCORE_ON!r})",
        ),
        (["run", "--scenario", "nosuch"], "unknown scenario 'nosuch'"),
        (["run", "--config", "/nonexistent/x.toml"], "is neither a built-in"),
    ],
)
def test_cli_bad_input_exits_2_without_traceback(args, message):
    """The CLI prints the error to stderr, exits 2 and shows no traceback."""
    proc = subprocess.run([sys.executable, "-m", "mrac_telemetry.cli", *args], capture_output=True, text=True)
    assert proc.returncode == 2
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stdout == ""
