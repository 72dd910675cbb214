"""The audit report: the seed run's resets explained and judged, verdicts, jump analysis, trust,
near misses, performance, timeline, a log without decisions, a damaged log, a new config; every
report validates against replay/audit/schema.json."""

from __future__ import annotations

import functools
import json
import math

import attrs
import numpy as np
import pytest
from audit.audit_logs import SAMPLE_LOGS, sample_log, sample_report
from support import GOLDEN, ROOT

from mrac_telemetry.config import builtin
from mrac_telemetry.scenarios import Label
from replay.audit.analysis import audit, verdict_of


@functools.lru_cache(maxsize=1)
def _validator():
    import jsonschema

    schema = json.loads((ROOT / "replay" / "audit" / "schema.json").read_text("utf-8"))
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema, format_checker=jsonschema.FormatChecker())


def validate(report: dict) -> None:
    """Raise when ``report`` (after a JSON round trip: no NaN/inf allowed) breaks the schema."""
    data = json.loads(json.dumps(report, allow_nan=False))
    errors = sorted(_validator().iter_errors(data), key=lambda e: list(e.path))
    assert not errors, [f"{'/'.join(map(str, e.path))}: {e.message[:200]}" for e in errors[:5]]


# --------------------------------------------------------------------------- the seed run (must show)


def seed_resets():
    return [d for d in sample_report("seed")["decisions"] if d["kind"] == "soft_reset"]


def test_seed_report_states_both_resets():
    """The seed run's report holds exactly its two resets, at 43.30 s and 58.40 s."""
    assert [(d["step"], round(d["t"], 2)) for d in seed_resets()] == [(4330, 43.30), (5840, 58.40)]


def test_seed_resets_justified_inside_bias_with_delay_from_onset():
    """Both resets lie inside the 35-65 s bias: justified, delays 8.30 s and 23.40 s from its onset."""
    resets = seed_resets()
    assert [d["verdict"] for d in resets] == ["justified", "justified"]
    assert [d["label"] for d in resets] == ["sensor_bias", "sensor_bias"]
    assert [round(d["detection_delay_s"], 2) for d in resets] == [8.30, 23.40]
    assert sample_report("seed")["counts"] == {
        "justified": 2,
        "tolerable": 0,
        "false": 0,
        "premature": 0,
        "unlabelled": 0,
        "total": 2,
    }


def test_seed_resets_dominant_term_and_thresholds():
    """Each reset names its dominant weighted term (the error term), the thresholds and counters in force."""
    for d in seed_resets():
        assert d["dominant_term"] == "c_error"
        assert d["terms"]["c_error"] == max(v for v in d["terms"].values() if v is not None)
        assert d["thresholds"] == {"score_on": 0.65, "score_off": 0.36, "N_p": 70, "N_d": 800}
        assert d["score"] > 0.65 or d["persistence"]["count"] >= 70
        assert "score_on (J_on) = 0.65" in d["reason"] and d["reason_code"][0] == "score"


def test_seed_resets_theta_before_and_after_from_events():
    """θ before and after are the recorded event's, and the soft reset moved θ 55 % toward θ_s."""
    log = sample_log("seed")
    safe = np.array(log.config.theta_safe)
    for d in seed_resets():
        ev = log.events[d["index"]]
        assert d["theta_before"] == list(ev["theta_before"][:2]) and d["theta_after"] == list(ev["theta_after"][:2])
        expect = 0.45 * np.array(d["theta_before"]) + 0.55 * safe
        assert np.allclose(d["theta_after"], expect, rtol=0, atol=1e-12)
        assert d["distance_to_theta_s"]["after"] < d["distance_to_theta_s"]["before"]


def test_seed_jump_analysis_against_true_plant():
    """θ* from the recorded true plant; ‖θ̃‖ and V = θ̃ᵀΓ⁻¹θ̃ before and after, recomputed here."""
    cfg = sample_log("seed").config
    star = np.array(
        [(cfg.reference_model.a_m - cfg.plant.a_p) / cfg.plant.b_p, cfg.reference_model.b_m / cfg.plant.b_p]
    )
    gamma = np.array(cfg.adaptation.gamma)
    for d in seed_resets():
        j = d["jump"]
        assert j["theta_star_source"] == "true plant" and np.allclose(j["theta_star"], star)
        for side in ("before", "after"):
            err = np.array(d[f"theta_{side}"]) - star
            assert j[f"param_error_{side}"] == pytest.approx(np.linalg.norm(err), rel=1e-12)
            assert j[f"V_{side}"] == pytest.approx(float(err @ (err / gamma)), rel=1e-12)
        assert j["improved"] == (j["V_after"] < j["V_before"])


def test_csv_jump_uses_identified_plant_with_r_squared():
    """A seed CSV has no true plant: θ* comes from the identified plant, labelled with its R²."""
    from replay.loader import load

    report = audit(load(GOLDEN / "seed_python.csv"))
    validate(report)
    sources = {d["jump"]["theta_star_source"] for d in report["decisions"]}
    assert len(sources) == 1 and sources.pop().startswith("identified plant (R²=")
    assert [d["step"] for d in report["decisions"]] == [4330, 5840]
    assert all(all(math.isfinite(v) for v in d["theta_before"]) for d in report["decisions"])


# --------------------------------------------------------------------------- verdicts


LABELS = (
    Label(10.0, 20.0, "bias", "intervene"),
    Label(15.0, 30.0, "weak", "tolerate"),
    Label(40.0, 50.0, "change", "adapt"),
)
VERDICT_CASES = [
    (12.0, LABELS, "justified", "bias"),
    (16.0, LABELS, "justified", "bias"),  # intervene beats tolerate
    (25.0, LABELS, "tolerable", "weak"),
    (45.0, LABELS, "premature", "change"),
    (35.0, LABELS, "false", None),
    (20.0, LABELS, "tolerable", "weak"),  # intervals are [start, end)
    (12.0, (), "unlabelled", None),
]


@pytest.mark.parametrize("t, labels, verdict, label", VERDICT_CASES)
def test_verdict_against_labels(t, labels, verdict, label):
    """intervene -> justified, tolerate -> tolerable, adapt -> premature, none -> false, no labels -> unlabelled."""
    got, found = verdict_of(t, labels)
    assert got == verdict and (None if found is None else found.kind) == label


@pytest.mark.parametrize("t, labels", [(12.0, LABELS), (35.0, LABELS), (12.0, ())])
def test_non_intervention_is_not_judged(t, labels):
    """A recovery or return to NORMAL gets verdict n/a, never false or justified, whatever the labels."""
    assert verdict_of(t, labels, intervention=False)[0] == "n/a"


# --------------------------------------------------------------------------- run-level sections


@pytest.mark.parametrize("name", SAMPLE_LOGS)
def test_sample_reports_validate(name):
    """Every sample log's report validates against the JSON Schema."""
    validate(sample_report(name))


@pytest.mark.parametrize("name", SAMPLE_LOGS)
def test_timeline_envelope_bounds_every_sample(name):
    """At most ~2000 points; each bucket's min/max bound every sample of J and u_act in it."""
    log, tl = sample_log(name), sample_report(name)["timeline"]
    assert len(tl["t"]) <= 2000 and tl["bucket"] == math.ceil(log.steps / 2000)
    b = tl["bucket"]
    for series in ("J", "u_act"):
        col = log.samples[series]
        for i, (lo, hi) in enumerate(zip(tl["series"][series]["min"], tl["series"][series]["max"])):
            chunk = col[i * b : (i + 1) * b]
            assert lo <= chunk.min() + 1e-6 and hi >= chunk.max() - 1e-6


def test_near_misses_are_high_long_and_decision_free():
    """Each near miss: J > 95 % of J_on for >= T_p/2 in NORMAL mode, and no decision inside."""
    log, report = sample_log("bias"), sample_report("bias")
    on, tp = log.config.supervisor.score_on, log.config.supervisor.persistence_time
    steps = [d["step"] for d in report["decisions"]]
    assert report["near_misses"]
    for nm in report["near_misses"]:
        run = log.samples[nm["step_start"] : nm["step_end"] + 1]
        assert (run["J"] > 0.95 * on).all() and (run["mode"] == 0).all()
        assert (nm["step_end"] - nm["step_start"] + 1) * log.dt >= tp / 2 - 1e-9
        assert not any(nm["step_start"] <= s <= nm["step_end"] for s in steps)
        assert nm["fraction_of_score_on"] == pytest.approx(nm["max_J"] / on)


def test_performance_partitions_iae():
    """IAE per label interval plus outside adds up to the whole run's Σ|e|·dt (labels do not overlap here)."""
    log, perf = sample_log("bias"), sample_report("bias")["performance"]
    total = float(np.nansum(np.abs(log.samples["e"])) * log.dt)
    parts = sum(i["iae_e"] for i in perf["intervals"]) + perf["outside"]["iae_e"]
    assert parts == pytest.approx(total, rel=1e-12)


def test_bumpless_jump_measured_on_applied_control():
    """The control jump is |u_act[k] - u_act[k-1]| at the decision step."""
    log = sample_log("saturation")
    for d in sample_report("saturation")["decisions"]:
        k = d["step"]
        assert d["bumpless"]["mode"] == "blend" and d["bumpless"]["rate_limit"] is None
        assert d["bumpless"]["control_jump"] == pytest.approx(
            abs(log.samples["u_act"][k] - log.samples["u_act"][k - 1])
        )


def test_decision_window_raw_samples_around_the_decision():
    """The window holds the raw samples from pre_window before to post_window after the decision."""
    log = sample_log("seed")
    d = seed_resets()[0]
    w = d["window"]
    assert w["stride"] == 1 and len(w["t"]) == 401
    assert w["t"][200] == pytest.approx(d["t"]) and w["J"][200] == pytest.approx(log.samples["J"][d["step"]], abs=1e-6)


# --------------------------------------------------------------------------- trust, damage, no decisions


def test_trust_reduced_when_evidence_window_meets_a_gap():
    """A gap inside a decision's persistence + pre-window reduces its trust and is named."""
    log = attrs.evolve(sample_log("bias"), gaps=[(3100, 20)])
    report = audit(log, margins=False)
    validate(report)
    first = report["decisions"][0]
    assert first["step"] == 3245 and first["trust"] == "reduced"
    assert "steps 3100-3119" in first["trust_reason"]
    assert all(d["trust"] == "full" for d in report["decisions"][1:])


def test_log_without_decisions_says_so():
    """A run without any decision still gets a full, valid report that says so."""
    from mrac_telemetry.loop import simulate
    from mrac_telemetry.scenarios import make_scenario
    from replay.run_log import RunLog

    cfg = builtin("recommended")
    report = audit(RunLog.from_result(simulate(cfg, make_scenario("nominal", cfg))))
    validate(report)
    assert report["decisions"] == [] and report["counts"]["total"] == 0
    assert {"name": "decisions", "ran": True, "detail": "the log holds no supervisor decision"} in report["checks"]


@pytest.fixture(scope="module")
def truncated_bias(tmp_path_factory):
    data = (ROOT / "sample_logs" / "bias" / "run.mcap").read_bytes()
    path = tmp_path_factory.mktemp("damaged") / "run.mcap"
    path.write_bytes(data[: len(data) // 2])
    return path


def test_damaged_log_reports_what_is_intact(truncated_bias):
    """A truncated MCAP gets a report of its intact part: the damage stated, the lost tail a gap."""
    from replay.loader import load

    log = load(truncated_bias)
    report = audit(log)
    validate(report)
    dmg = report["log"]["damage"]
    assert not dmg["intact"] and dmg["statement"] == log.damage.statement and dmg["lost_samples"] > 0
    assert report["gaps"][-1]["reason"] == "damaged" and report["gaps"][-1]["step_end"] == 9999
    intact = {d["step"] for d in sample_report("bias")["decisions"] if d["step"] < log.steps}
    assert {d["step"] for d in report["decisions"]} == intact and intact


# --------------------------------------------------------------------------- under a new config


def test_new_config_diff_shadow_and_resimulate():
    """Under dwell_time = 20 the seed run's second reset is removed in shadow and in resimulate."""
    log = sample_log("seed")
    report = audit(log, log.config.with_overrides({"supervisor.dwell_time": 20.0}), margins=False)
    validate(report)
    assert report["config"]["changed_keys"] == {"supervisor.dwell_time": {"recorded": 8.0, "new": 20.0}}
    for view in ("shadow", "resimulate"):
        diff = report["under_new_config"][view]
        assert [d["step"] for d in diff["removed"]] == [5840] and [d["step"] for d in diff["unchanged"]] == [4330]
        assert diff["first_divergent_step"] == 5840 and diff["counts"]["justified"] == 1


def test_decisions_after_a_lost_stretch_are_not_replayable():
    """Samples lost mid-run: decisions after the loss keep their recorded facts, their margins are
    null with status not_replayable, and the lost stretch is a gap."""
    import numpy as np

    full = sample_log("bias")
    keep = np.r_[0:4000, 4100 : full.steps]
    log = attrs.evolve(full, samples=full.samples[keep])
    report = audit(log)
    validate(report)
    assert report["gaps"] == [
        {
            "t_start": 40.0,
            "t_end": 41.0,
            "step_start": 4000,
            "step_end": 4099,
            "samples_lost": 100,
            "reason": "missing samples",
        }
    ]
    before = [d for d in report["decisions"] if d["step"] < 4000]
    after = [d for d in report["decisions"] if d["step"] >= 4100]
    assert before and after
    assert all(m["status"] == "found" or m["status"] == "none" for d in before for m in d["margin_search"].values())
    assert all(
        m["status"] == "not_replayable" and m["change"] is None for d in after for m in d["margin_search"].values()
    )
