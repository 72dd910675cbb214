"""Scenario library: names, reproducibility, ground truth, and the run command."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from mrac_telemetry.config import builtin
from mrac_telemetry.errors import ScenarioError
from mrac_telemetry.scenarios import EXPECTATIONS, SCENARIOS, make_scenario

LIBRARY = [
    "nominal",
    "bias",
    "dropout",
    "delay",
    "saturation",
    "weak-excitation",
    "plant-change",
    "unmodeled-dynamics",
    "combined",
    "drift",
    "combined-timing",
]
CFG = builtin("seed")


def test_library_names():
    """The library holds the seed scenario and the ten named scenarios."""
    assert set(SCENARIOS) == {"seed", *LIBRARY}


@pytest.mark.parametrize("name", LIBRARY)
def test_same_seed_same_inputs(name):
    """A scenario is a pure function of (config, seed)."""
    a, b = make_scenario(name, CFG, 11), make_scenario(name, CFG, 11)
    assert a.exo.tobytes() == b.exo.tobytes()
    assert a.labels == b.labels


@pytest.mark.parametrize("name", [n for n in LIBRARY if n != "nominal"])
def test_different_seeds_differ(name):
    """Different seeds draw different faults or noise."""
    a, b = make_scenario(name, CFG, 1), make_scenario(name, CFG, 2)
    assert a.exo.tobytes() != b.exo.tobytes()


@pytest.mark.parametrize(
    ("name", "kind", "expect"),
    [
        ("bias", "sensor_bias", "intervene"),
        ("dropout", "sensor_dropout", "intervene"),
        ("delay", "measurement_delay", "intervene"),
        ("saturation", "actuator_saturation", "intervene"),
        ("weak-excitation", "weak_excitation", "tolerate"),
        ("plant-change", "plant_change", "adapt"),
        ("unmodeled-dynamics", "unmodeled_dynamics", "tolerate"),
    ],
)
def test_labels_name_the_fault(name, kind, expect):
    """Each scenario labels its fault interval with the expected supervisor response."""
    scenario = make_scenario(name, CFG, 5)
    kinds = {(label.kind, label.expect) for label in scenario.labels}
    assert (kind, expect) in kinds
    for label in scenario.labels:
        assert 0.0 <= label.start < label.end <= scenario.duration + 1e-9
        assert label.expect in EXPECTATIONS


@pytest.mark.parametrize(
    ("name", "column"),
    [("bias", "bias"), ("dropout", "dropout"), ("delay", "delay"), ("saturation", "u_limit"), ("plant-change", "a_p")],
)
def test_fault_lives_inside_its_label(name, column):
    """The injected fault is nonzero (or changed) exactly inside its labelled interval."""
    scenario = make_scenario(name, CFG, 3)
    t = np.arange(scenario.steps) * scenario.dt
    values = scenario.exo[column]
    nominal = {"u_limit": np.inf, "a_p": CFG.plant.a_p}.get(column, 0)
    changed = values != nominal
    inside = np.zeros(scenario.steps, bool)
    for label in scenario.labels:
        inside |= (t >= label.start) & (t < label.end)
    assert changed.any()
    assert not (changed & ~inside).any()


def test_unmodeled_dynamics_sets_poles():
    """The unmodeled-dynamics scenario adds actuator and sensor poles to the true plant."""
    scenario = make_scenario("unmodeled-dynamics", CFG, 0)
    assert scenario.actuator_tau > 0 and scenario.sensor_tau > 0


def test_seed_scenario_is_the_lessons():
    """The seed scenario: 12,000 steps, bias 0.5 in [35, 65) s, plant change at 75 s."""
    scenario = make_scenario("seed", CFG)
    t = np.arange(scenario.steps) * CFG.dt
    assert scenario.steps == 12000 and scenario.seed == 4
    assert np.array_equal(scenario.exo["bias"] == 0.5, (t >= 35.0) & (t < 65.0))
    assert np.array_equal(scenario.exo["a_p"] == -1.05, t >= 75.0)


@pytest.mark.parametrize("seed", [-1, 1.5, True])
def test_bad_seed_rejected(seed):
    """A negative, fractional or boolean seed is refused with a message naming it."""
    with pytest.raises(ScenarioError, match="seed must be a non-negative integer"):
        make_scenario("bias", CFG, seed)


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "mrac_telemetry.cli", *args], capture_output=True, text=True)


def test_run_json_summary():
    """`run --json` prints reset steps and times, the final theta and the config hash."""
    proc = run_cli("run", "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["reset_steps"] == [4330, 5840]
    assert [round(t, 2) for t in summary["reset_times"]] == [43.3, 58.4]
    assert summary["config_hash"] == builtin("seed").hash
    assert len(summary["final_theta"]) == 2


def test_run_any_scenario_with_seed():
    """`run --scenario NAME --seed N` runs a library scenario and reports it."""
    proc = run_cli("run", "--scenario", "bias", "--seed", "3", "--config", "recommended", "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert (summary["scenario"], summary["seed"], summary["config_name"]) == ("bias", 3, "recommended")
    assert len(summary["reset_steps"]) >= 1


def test_scenarios_command_lists_all():
    """`scenarios` prints one line per scenario."""
    proc = run_cli("scenarios")
    lines = proc.stdout.strip().splitlines()
    assert proc.returncode == 0
    assert [line.split()[0] for line in lines] == list(SCENARIOS)


def test_run_csv_has_seed_header(tmp_path):
    """`run --csv` writes the seed's 15-column CSV."""
    out = tmp_path / "run.csv"
    proc = run_cli("run", "--csv", str(out))
    assert proc.returncode == 0, proc.stderr
    header = out.read_text().splitlines()[0]
    assert (
        header
        == "time,x,x_model,reference,tracking_error,control,kx_hat,kr_hat,monitor_score,error_rms,parameter_ratio,lambda_min_gramian,saturation_ewma,alarm,frozen"
    )


def test_scenario_dt_must_match_config():
    """Running a scenario built for another dt is refused with both values named."""
    from mrac_telemetry.loop import simulate

    scenario = make_scenario("nominal", CFG, 0)
    other = CFG.with_overrides({"dt": CFG.dt / 2})
    with pytest.raises(ScenarioError, match=rf"built for dt = {CFG.dt!r} but the config has dt = {CFG.dt / 2!r}"):
        simulate(other, scenario)
