"""Long scenarios: block-wise generation, durations, repeated faults, the drift scenario, the streamed loop."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest

from mrac_telemetry.config import builtin
from mrac_telemetry.errors import ScenarioError
from mrac_telemetry.loop import simulate
from mrac_telemetry.scenarios import REPEAT_PERIOD, SCENARIOS, default_duration, make_scenario, parse_duration

CFG = builtin("seed")
BLOCK_SIZES = (1, 64, 777, 2048, 65536)

# sha256 (first 16 hex digits) of exo bytes + labels + description + poles, from the whole-array
# generation before block-wise generation replaced it (seed config, default seeds)
DEFAULT_DIGESTS = {
    "seed": "0201cffdbe1c9b2f",
    "nominal": "304605e9ebbcab5f",
    "bias": "8c53be8622cce96c",
    "dropout": "7bd5cb3953604420",
    "delay": "df0b7f9b479fa847",
    "saturation": "7243eea78e868a0b",
    "weak-excitation": "70e7bf236fc57b37",
    "plant-change": "1903f3e2601d8af2",
    "unmodeled-dynamics": "547033e132912431",
    "combined": "17a7fc52440b0576",
}


def _digest(scenario) -> str:
    data = scenario.exo.tobytes() + repr([label.to_dict() for label in scenario.labels]).encode()
    data += repr((scenario.description, scenario.actuator_tau, scenario.sensor_tau)).encode()
    return hashlib.sha256(data).hexdigest()[:16]


@pytest.mark.parametrize("name", sorted(DEFAULT_DIGESTS))
def test_default_scenario_bits_unchanged(name):
    """Every existing scenario's inputs, labels and text are those of the whole-array generation."""
    assert _digest(make_scenario(name, CFG)) == DEFAULT_DIGESTS[name]


def _blockwise(scenario, size: int) -> np.ndarray:
    return np.concatenate([rows for _, rows in scenario.source.blocks(size)])


@pytest.mark.parametrize("name", list(SCENARIOS))
@pytest.mark.parametrize("duration", [None, "25min"])
def test_blockwise_equals_whole(name, duration):
    """Rows generated in blocks of any size are bit for bit the rows generated at once."""
    scenario = make_scenario(name, CFG, None, duration, materialize=False)
    whole = scenario.source.whole().tobytes()
    for size in BLOCK_SIZES:
        if size == 1 and scenario.steps > 20_000:
            continue  # one row at a time over a long run only costs time; 64 covers odd boundaries
        assert _blockwise(scenario, size).tobytes() == whole, size


@pytest.mark.parametrize("name", [n for n in SCENARIOS if n != "drift"])
def test_long_run_starts_with_the_default_run(name):
    """A lengthened scenario's first default-duration rows are the default scenario's."""
    default = make_scenario(name, CFG)
    long = make_scenario(name, CFG, None, "25min", materialize=False)
    head = next(long.source.blocks(default.steps))[1]
    assert head.tobytes() == default.exo.tobytes()


@pytest.mark.parametrize(
    ("name", "kind"),
    [
        ("bias", "sensor_bias"),
        ("dropout", "sensor_dropout"),
        ("delay", "measurement_delay"),
        ("saturation", "actuator_saturation"),
        ("combined", "actuator_saturation"),
    ],
)
def test_faults_repeat_with_labels(name, kind):
    """Over 25 minutes a fault recurs in every 10-minute period, each labelled inside its period."""
    scenario = make_scenario(name, CFG, None, "25min", materialize=False)
    starts = [label.start for label in scenario.labels if label.kind == kind]
    periods = {int(start // REPEAT_PERIOD) for start in starts}
    assert periods == {0, 1, 2}
    for label in scenario.labels:
        assert 0.0 <= label.start < label.end <= scenario.duration + 1e-9


def test_repeated_fault_is_in_the_inputs():
    """Each repeated bias window of a long bias run carries its bias, and none lies outside the labels."""
    scenario = make_scenario("bias", CFG, None, "25min")
    t = np.arange(scenario.steps) * CFG.dt
    inside = np.zeros(scenario.steps, bool)
    for label in scenario.labels:
        window = (t >= label.start) & (t < label.end)
        assert (scenario.exo["bias"][window] != 0).all()
        inside |= window
    assert (scenario.exo["bias"][~inside] == 0).all()


def test_persistent_conditions_last_to_the_end():
    """A weak reference, a changed plant and unmodeled poles are labelled to the end of a long run."""
    for name in ("weak-excitation", "plant-change", "unmodeled-dynamics"):
        scenario = make_scenario(name, CFG, None, "25min", materialize=False)
        assert len(scenario.labels) == 1
        assert scenario.labels[0].end == pytest.approx(scenario.duration)


def test_drift_bias_grows_slowly():
    """The drift scenario's bias is flat, then grows monotonically to its final size at the end."""
    scenario = make_scenario("drift", CFG, None, "2h", materialize=False)
    assert scenario.duration == pytest.approx(7200.0)
    bias = np.concatenate([rows["bias"] for _, rows in scenario.source.blocks(1 << 16)])
    magnitude = np.abs(bias)
    assert magnitude[0] == 0.0 and 0.4 <= magnitude[-1] <= 0.7
    assert (np.diff(magnitude) >= -1e-15).all()
    intervene = [label for label in scenario.labels if label.expect == "intervene"]
    assert len(intervene) == 1
    crossing = int(intervene[0].start / CFG.dt)
    assert magnitude[crossing] == pytest.approx(0.35, abs=1e-3)


def test_drift_default_duration_is_half_an_hour():
    """Without --duration the drift scenario lasts 30 minutes."""
    assert default_duration("drift") == 1800.0
    assert make_scenario("drift", CFG, materialize=False).steps == 180_000


@pytest.mark.parametrize(
    ("text", "seconds"),
    [("10h", 36000.0), ("90min", 5400.0), ("30s", 30.0), ("12.5", 12.5), (45, 45.0), ("1e2s", 100.0)],
)
def test_parse_duration(text, seconds):
    """Durations take s, min or h suffixes, or plain seconds."""
    assert parse_duration(text) == seconds


@pytest.mark.parametrize("text", ["", "10q", "-5s", "0h", "h", "1 day", "inf"])
def test_bad_duration_rejected(text):
    """A duration that is not a positive number with s, min or h is refused by name."""
    with pytest.raises(ScenarioError, match="duration"):
        make_scenario("bias", CFG, None, text)


def test_duration_shorter_than_a_step_rejected():
    """A duration below one step is refused."""
    with pytest.raises(ScenarioError, match="shorter than one step"):
        make_scenario("bias", CFG, None, 0.001)


@pytest.mark.parametrize("name", ["seed", "combined", "drift"])
def test_streamed_loop_equals_materialized(name):
    """The loop pulling generated blocks records the same samples and events as with the whole inputs."""
    cfg = builtin("recommended")
    streamed = simulate(cfg, make_scenario(name, cfg, None, "3min", materialize=False))
    whole = simulate(cfg, make_scenario(name, cfg, None, "3min"))
    assert streamed.samples.tobytes() == whole.samples.tobytes()
    assert streamed.events.tobytes() == whole.events.tobytes()


def test_summary_run_keeps_last_sample_only():
    """Without keep_samples the run keeps every event and only its last sample."""
    cfg = builtin("recommended")
    scenario = make_scenario("bias", cfg, None, "25min", materialize=False)
    full = simulate(cfg, scenario)
    summary = simulate(cfg, scenario, keep_samples=False)
    assert len(summary.samples) == 1
    assert summary.samples.tobytes() == full.samples[-1:].tobytes()
    assert summary.events.tobytes() == full.events.tobytes()


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "mrac_telemetry.cli", *args], capture_output=True, text=True)


def test_run_duration_flag():
    """run --duration lengthens the scenario: steps follow the duration and dt."""
    proc = _cli("run", "--scenario", "dropout", "--duration", "15min", "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["steps"] == 90_000


def test_run_csv_over_budget_refused():
    """run --csv over the in-memory budget exits 2 with a message naming the budget."""
    proc = _cli("run", "--scenario", "nominal", "--duration", "10h", "--csv", "never.csv")
    assert proc.returncode == 2
    assert "budget" in proc.stderr and "Traceback" not in proc.stderr
