"""Readers: seed CSV in every program's float format, reconstruction, RunLog views, bad input."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support import GOLDEN

from mrac_telemetry.errors import LogFormatError
from mrac_telemetry.sinks.seed_csv import SEED_CSV_COLUMNS, write_seed_csv
from replay.loader import load
from replay.seed_csv_reader import parse_number, read_seed_csv

FORMATS = ["python", "cpp", "java", "matlab_synth", "mathematica_synth"]
HEADER = ",".join(SEED_CSV_COLUMNS)


def reference_frame(name):
    """An independent parse of a fixture: pandas, except the Mathematica synth, whose values
    are the Python file's (it was written with round-trip digits)."""
    if name == "mathematica_synth":
        name = "python"
    return pd.read_csv(GOLDEN / f"seed_{name}.csv")


@pytest.mark.parametrize(
    "text, value",
    [
        ("0.0", 0.0),
        ("0", 0.0),
        ("0.", 0.0),
        ("0.00000000000", 0.0),
        ("-7.149790338793206e-06", -7.149790338793206e-06),
        ("1.2*^-9", 1.2e-9),
        ("-3.5*^-7", -3.5e-7),
        ("1.*^16", 1e16),
        ("4.03399332739e-08", 4.03399332739e-08),
        (" 0.25 ", 0.25),
        ("1", 1.0),
    ],
)
def test_parse_number_formats(text, value):
    """Every program's float spelling parses to the intended double."""
    assert parse_number(text) == value


@pytest.mark.parametrize("text", ["NaN", "nan", "Inf", "-Inf", "Infinity", "inf"])
def test_parse_number_non_finite(text):
    """The non-finite spellings of MATLAB, Java, C++ and Python parse."""
    assert not math.isfinite(parse_number(text))


@pytest.mark.parametrize("text", ["", "abc", "1_000", "0x10", "1.2.3", "--1", "1e", "True"])
def test_parse_number_rejects(text):
    """Anything else is not a number."""
    with pytest.raises(ValueError):
        parse_number(text)


@pytest.mark.parametrize("name", FORMATS)
def test_csv_recorded_columns_exact(name):
    """Each format's recorded columns load exactly as written (round-trip parsing)."""
    log = load(GOLDEN / f"seed_{name}.csv")
    g = reference_frame(name)
    assert log.steps == len(g) == 12000
    s = log.samples
    pairs = {
        "x": s["x"],
        "x_model": s["x_m"],
        "reference": s["r"],
        "tracking_error": s["e"],
        "control": s["u_act"],
        "kx_hat": s["theta"][:, 0],
        "kr_hat": s["theta"][:, 1],
        "monitor_score": s["J"],
        "parameter_ratio": s["B"],
        "lambda_min_gramian": s["lambda_min"],
        "saturation_ewma": s["S"],
        "alarm": s["alarm"],
        "frozen": s["frozen"],
    }
    for column, values in pairs.items():
        assert np.array_equal(values, g[column].to_numpy()), column


def test_csv_reconstructs_measured_output(python_csv):
    """y = tracking_error + x_model and phi = [y, r]."""
    s = python_csv.samples
    assert np.array_equal(s["y"], s["e"] + s["x_m"])
    assert np.array_equal(s["phi"][:, 0], s["y"])
    assert np.array_equal(s["phi"][:, 1], s["r"])


def test_csv_theta_entering_is_previous_row(python_csv, seed_config):
    """The estimate entering step k is row k-1's, theta_safe before the first row."""
    th = python_csv.theta_entering
    assert tuple(th[0]) == seed_config.theta_safe
    assert np.array_equal(th[1:], python_csv.samples["theta"][:-1])


def test_csv_freeze_entering_counts_down_after_reset(python_csv):
    """After the reset at step 4330 the counter enters 4331 at 200 and reaches 1 at step 4530."""
    fz = python_csv.freeze_entering
    assert fz[4330] == 0
    assert fz[4331] == 200
    assert fz[4530] == 1
    assert fz[4531] == 0
    assert fz[4331:4531].tolist() == list(range(200, 0, -1))


def test_csv_freeze_entering_matches_kernel_counter(python_csv, seed_run):
    """The reconstructed counter leaves exactly the recorded rows frozen when the kernel decrements it."""
    fz = python_csv.freeze_entering
    frozen_after = (np.maximum(fz - 1, 0) > 0) | np.isin(np.arange(len(fz)), python_csv.reset_events["step"])
    assert np.array_equal(frozen_after.astype(np.uint8), seed_run.samples["frozen"])


def test_csv_reconstructed_fields_documented(python_csv):
    """Every reconstructed field carries the statement of how it was obtained."""
    for name in ("y", "theta_dot", "u_cmd", "R", "E", "u_limit"):
        assert name in python_csv.reconstructed
    assert "J" in python_csv.recorded and "J" not in python_csv.reconstructed


def test_csv_theta_dot_from_law_matches_simulation(python_csv, seed_run):
    """theta_dot reconstructed by the law matches the simulated run's (y = e + x_m is exact to an ulp)."""
    np.testing.assert_allclose(python_csv.samples["theta_dot"], seed_run.samples["theta_dot"], rtol=1e-9, atol=1e-12)


def test_csv_reset_events_from_alarm_edges(python_csv):
    """Reset events sit at the alarm's rising edges with the row's score."""
    ev = python_csv.reset_events
    assert ev["step"].tolist() == [4330, 5840]
    assert np.array_equal(ev["score"], python_csv.samples["J"][[4330, 5840]])


def test_csv_seed_labels_attached(python_csv):
    """A seed-length CSV carries the seed scenario's ground truth."""
    assert [(lb.start, lb.end, lb.expect) for lb in python_csv.labels] == [
        (35.0, 65.0, "intervene"),
        (75.0, 120.0, "adapt"),
        (85.0, 120.0, "tolerate"),
    ]


def test_csv_not_simulated(python_csv):
    """A CSV log has no exogenous inputs: asking for them is an error."""
    assert not python_csv.simulated
    with pytest.raises(LogFormatError, match="no exogenous inputs"):
        python_csv.exogenous()


def test_written_csv_loads_back(seed_run, tmp_path):
    """The project's own seed-CSV writer output loads with identical recorded columns."""
    path = tmp_path / "own.csv"
    write_seed_csv(path, seed_run.samples)
    log = load(path)
    assert np.array_equal(log.samples["J"], seed_run.samples["J"])
    assert np.array_equal(log.samples["theta"], seed_run.samples["theta"])


# ------------------------------------------------------------------------- RunLog views


def test_columns_split_vectors(seed_log):
    """The dict-of-columns view splits theta into theta_0, theta_1 and hides padding."""
    cols = seed_log.columns
    assert np.array_equal(cols["theta_1"], seed_log.samples["theta"][:, 1])
    assert "_pad" not in cols and "theta" not in cols
    assert all(v.ndim == 1 and len(v) == seed_log.steps for v in cols.values())


def test_to_pandas_indexed_by_step(seed_log):
    """to_pandas gives one row per step with the config hash in attrs."""
    frame = seed_log.to_pandas()
    assert frame.index.name == "step" and len(frame) == 12000
    assert frame["J"].to_numpy().tolist() == seed_log.samples["J"].tolist()
    assert frame.attrs["config_hash"] == seed_log.config.hash


def test_to_arrow_carries_config(seed_log):
    """to_arrow's schema metadata holds the config TOML and its hash."""
    from mrac_telemetry.config import Config

    table = seed_log.to_arrow()
    meta = table.schema.metadata
    assert Config.from_toml(meta[b"config_toml"].decode()).hash == seed_log.config.hash
    assert table.num_rows == 12000
    assert table.column("J").to_numpy().tolist() == seed_log.samples["J"].tolist()


def test_events_frame(seed_log):
    """events_frame names the kinds and reasons."""
    frame = seed_log.events_frame()
    assert frame["kind_name"].tolist() == ["soft_reset", "soft_reset"]
    assert frame["reasons"].str.contains("score").all()


def test_from_result_exogenous_round_trip(seed_log, seed_run):
    """A simulated log's exogenous inputs rebuild the scenario's exactly."""
    exo = seed_log.exogenous()
    for name in seed_run.scenario.exo.dtype.names:
        if name.startswith("_"):
            continue
        assert np.array_equal(exo[name], seed_run.scenario.exo[name]), name


# ------------------------------------------------------------------------- bad input


def _rows(n=3):
    path = GOLDEN / "seed_python.csv"
    return path.read_text().splitlines()[1 : n + 1]


def _write(tmp_path, text, name="bad.csv"):
    p = tmp_path / name
    p.write_bytes(text.encode() if isinstance(text, str) else text)
    return p


BAD_CSV = [
    ("empty", "", "empty file (expected the seed's 15-column header)"),
    (
        "wrong header",
        HEADER.replace("x_model", "xm") + "\n" + "\n".join(_rows()) + "\n",
        "line 1, column 3: expected header field 'x_model', got 'xm' (the seed's header is " + HEADER + ")",
    ),
    (
        "short header",
        ",".join(SEED_CSV_COLUMNS[:14]) + "\n",
        "line 1: expected the seed's 15 header fields, got 14 (the seed's header is " + HEADER + ")",
    ),
    ("header only", HEADER + "\n", "no data rows after the header"),
    (
        "non-numeric",
        HEADER + "\n" + _rows()[0] + "\n" + _rows()[1].replace(_rows()[1].split(",")[8], "high", 1) + "\n",
        "line 3, column 9 (monitor_score): expected a number, got 'high'",
    ),
    (
        "empty field",
        HEADER + "\n" + _rows()[0].replace(_rows()[0].split(",")[4], "", 1) + "\n",
        "line 2, column 5 (tracking_error): expected a number, got ''",
    ),
    (
        "short row",
        HEADER + "\n" + _rows()[0] + "\n" + ",".join(_rows()[1].split(",")[:14]) + "\n" + _rows()[2] + "\n",
        "line 3: expected 15 fields, got 14",
    ),
    (
        "long row",
        HEADER + "\n" + _rows()[0] + ",0.0\n",
        "line 2: expected 15 fields, got 16",
    ),
    (
        "time not k*dt",
        HEADER + "\n" + _rows()[0] + "\n" + _rows()[1].replace("0.01,", "0.5,", 1) + "\n",
        "line 3, column 1 (time): expected 0.01 (step 1 at dt = 0.01), got 0.5",
    ),
    (
        "flag not 0/1",
        HEADER + "\n" + _rows()[0][: _rows()[0].rindex(",")] + ",0.5\n",
        "line 2, column 15 (frozen): expected 0 or 1, got 0.5",
    ),
    ("not utf-8", (HEADER + "\n").encode() + b"\xff\xfe,1\n", "line 2: not UTF-8 text (invalid start byte)"),
]


@pytest.mark.parametrize("case, text, message", BAD_CSV, ids=[c[0] for c in BAD_CSV])
def test_bad_csv_message(tmp_path, case, text, message):
    """Bad CSV input raises LogFormatError naming the file, the line and the column."""
    path = _write(tmp_path, text)
    with pytest.raises(LogFormatError) as info:
        read_seed_csv(path)
    assert str(info.value).endswith(message)
    assert str(info.value).startswith(str(path))


def test_bad_csv_offset_points_at_line(tmp_path):
    """The error's offset is the byte offset of the bad field."""
    rows = _rows()
    bad = rows[1].split(",")
    bad[8] = "high"
    text = HEADER + "\n" + rows[0] + "\n" + ",".join(bad) + "\n"
    path = _write(tmp_path, text)
    with pytest.raises(LogFormatError) as info:
        read_seed_csv(path)
    assert text.encode()[info.value.offset :].startswith(b"high")


def test_truncated_last_line_is_damage(tmp_path):
    """A last line cut short without a line end keeps every complete row and states the loss."""
    rows = _rows(5)
    text = HEADER + "\r\n" + "\r\n".join(rows[:4]) + "\r\n" + rows[4][:40]
    log = read_seed_csv(_write(tmp_path, text))
    assert log.steps == 4
    assert log.damage is not None and log.damage.samples_lost == 1
    assert "line 6 is cut short" in log.damage.statement


def test_quoted_header_accepted(tmp_path):
    """A header with quoted fields (Mathematica's string export) is the seed's header."""
    text = ",".join(f'"{c}"' for c in SEED_CSV_COLUMNS) + "\n" + "\n".join(_rows()) + "\n"
    assert read_seed_csv(_write(tmp_path, text)).steps == 3


def test_unknown_suffix(tmp_path):
    """A file of unknown type is refused by name."""
    path = _write(tmp_path, "x", "run.txt")
    with pytest.raises(LogFormatError, match=r"unknown log type '\.txt' \(expected \.mcap, \.rrd or \.csv\)"):
        load(path)


def test_missing_file(tmp_path):
    """A missing file is named."""
    with pytest.raises(LogFormatError, match="no such file"):
        load(tmp_path / "absent.csv")


def test_csv_needs_two_parameters(tmp_path):
    """A config with a bias regressor (3 parameters) cannot describe a seed CSV."""
    from mrac_telemetry.config import builtin

    cfg = builtin("recommended").with_overrides(
        {
            "adaptation.regressor": "state_reference_bias",
            "adaptation.gamma": [10.0, 8.0, 1.0],
            "adaptation.lower": [-3.0, 0.2, -1.0],
            "adaptation.upper": [1.0, 3.0, 1.0],
        }
    )
    path = _write(tmp_path, HEADER + "\n" + "\n".join(_rows()) + "\n")
    with pytest.raises(LogFormatError, match="the seed CSV holds 2 parameters"):
        read_seed_csv(path, config=cfg)


# ------------------------------------------------------------------------- format properties


def _formats():
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "formats", __import__("pathlib").Path(__file__).with_name("formats.py")
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


FMT = _formats()


@settings(max_examples=300, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False))
def test_mathematica_inputform_round_trips(x):
    """Every machine real written the Mathematica way parses back to itself."""
    assert parse_number(FMT.mathematica_inputform(x)) == x


@settings(max_examples=300, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False, min_value=-1e300, max_value=1e300))
def test_matlab_g12_within_12_digits(x):
    """A MATLAB %.12g field parses to within half a unit of its 12th significant digit."""
    assert abs(parse_number(FMT.matlab_g12(x)) - x) <= 5e-12 * abs(x)


def test_to_pandas_names_the_modes(fault_logs):
    """to_pandas adds a categorical mode_name beside the integer mode."""
    frame = fault_logs["bias"].to_pandas()
    assert frame["mode_name"].dtype == "category"
    assert list(frame["mode_name"].cat.categories) == ["NORMAL", "HOLD", "FALLBACK"]
    assert (frame.loc[frame["mode"] == 1, "mode_name"] == "HOLD").all()


def test_to_arrow_dictionary_encodes_the_modes(seed_log):
    """to_arrow carries mode_name as a dictionary column."""
    import pyarrow as pa

    table = seed_log.to_arrow()
    assert pa.types.is_dictionary(table.schema.field("mode_name").type)
    assert set(table.column("mode_name").to_pylist()) == {"NORMAL"}


def test_events_frame_names_the_score_terms(seed_log):
    """events_frame gives the weighted score terms under the samples' names c_error ... c_excitation."""
    frame = seed_log.events_frame()
    terms = ["c_error", "c_boundary", "c_rate", "c_saturation", "c_excitation"]
    assert frame[terms].to_numpy().tolist() == seed_log.events["terms"].tolist()
    assert frame["kind_name"].dtype == "category" and frame["strategy_name"].tolist() == ["soft", "soft"]


def test_events_frame_of_a_quiet_run_has_its_columns(seed_log, fresh_log):
    """A log without events gives an empty frame with the same columns."""
    assert list(fresh_log(seed_log, events=seed_log.events[:0]).events_frame().columns) == list(
        seed_log.events_frame().columns
    )
