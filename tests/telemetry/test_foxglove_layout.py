"""docs/foxglove-layout.json: valid JSON naming only topics and fields the sample logs hold.

The schemas come from the logs themselves, read with the official mcap reader and turned into
google.protobuf descriptors; each path is resolved against them and evaluated on a decoded
message of its topic.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader

from mrac_telemetry.sinks.foxglove_layout import layout_json, message_paths
from mrac_telemetry.sinks.foxglove_paths import MessagePathError, parse_path, path_problem

ROOT = Path(__file__).resolve().parents[2]
LAYOUT = ROOT / "docs" / "foxglove-layout.json"
LOGS = sorted((ROOT / "sample_logs").glob("*/run.mcap"))


def log_schemas(path: Path) -> tuple[dict, dict]:
    """(topic -> message descriptor, topic -> first decoded message) of an MCAP file, from its own schemas."""
    descriptors, first = {}, {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        classes = {}
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            pool = descriptor_pool.DescriptorPool()
            for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                pool.Add(fd)
            descriptor = pool.FindMessageTypeByName(schema.name)
            descriptors[channel.topic] = descriptor
            classes[channel.topic] = message_factory.GetMessageClass(descriptor)
        for _, channel, message in reader.iter_messages():
            if channel.topic not in first:
                first[channel.topic] = classes[channel.topic].FromString(message.data)
            if len(first) == len(descriptors):
                break
    return descriptors, first


@pytest.fixture(scope="module")
def layout() -> dict:
    return json.loads(LAYOUT.read_text(encoding="utf-8"))


@pytest.fixture(scope="module", params=[p.parent.name for p in LOGS])
def schemas(request) -> tuple[dict, dict]:
    return log_schemas(ROOT / "sample_logs" / request.param / "run.mcap")


def test_layout_file_is_what_the_generator_writes():
    """The committed layout is the generator's output (scripts/make_foxglove_layout.py)."""
    assert LAYOUT.read_text(encoding="utf-8") == layout_json(p=2)


def test_layout_has_the_blueprint_panels(layout):
    """Six plots, a state-transition panel on the mode, the Log panel on /mrac/log, all placed in the tree."""
    ids = set(layout["configById"])
    kinds = sorted(i.split("!")[0] for i in ids)
    assert kinds.count("Plot") == 6 and "StateTransitions" in kinds and "RosOut" in kinds
    placed = set()

    def walk(node):
        if isinstance(node, str):
            placed.add(node)
        else:
            walk(node["first"])
            walk(node["second"])

    walk(layout["layout"])
    assert placed == ids


def test_every_layout_path_resolves_in_the_sample_logs(layout, schemas):
    """Every topic and field path the layout names resolves against the log's schemas and holds a value."""
    descriptors, first = schemas
    problems = [(panel, path_problem(path, want, descriptors, first)) for panel, path, want in message_paths(layout)]
    assert [p for p in problems if p[1] is not None] == []
    assert len(problems) >= 30  # the walk saw the layout's 30 plot series and more, not an empty list


@pytest.mark.parametrize(
    "path, want, needle",
    [
        ("/mrac/sample.dwel", "number", "has no field 'dwel'"),
        ("/mrac/samples.J", "number", "no topic /mrac/samples"),
        ("/mrac/sample.theta", "number", "names a array"),
        ("/mrac/sample.theta[2]", "number", "holds no value"),
        ("/mrac/sample.J[0]", "number", "not an array"),
        ("/mrac/event.reason_names[0]", "number", "not a number"),
        ("/mrac/event.dwell", "number", "holds no value"),  # unset before the first reset
        ("/mrac/limits.theta_lower", "scalar", "names a array"),
        ("/mrac/sample.J.x", "number", "not a message"),
        ("/mrac/sample.J.@abs", "number", "cannot read"),
        ("mrac/sample.J", "number", "does not start with a topic"),
        ("/mrac/log.message", "topic", "a topic is expected"),
        ("/mrac/sample.J", "message", "not a message"),
    ],
)
def test_checker_rejects_a_bad_path(path, want, needle):
    """A path the seed log cannot satisfy is reported, with the reason."""
    descriptors, first = log_schemas(ROOT / "sample_logs" / "seed" / "run.mcap")
    problem = path_problem(path, want, descriptors, first)
    assert problem is not None and needle in problem


def test_checker_fails_a_layout_with_a_bad_path(layout):
    """One misspelt field in a copy of the layout makes the layout check report it."""
    descriptors, first = log_schemas(ROOT / "sample_logs" / "seed" / "run.mcap")
    broken = json.loads(json.dumps(layout))
    broken["configById"]["Plot!score"]["paths"][0]["value"] = "/mrac/sample.score"
    problems = [path_problem(path, want, descriptors, first) for _, path, want in message_paths(broken)]
    assert [p for p in problems if p] == [
        "message path /mrac/sample.score: mrac.Sample has no field 'score' ("
        + ", ".join(sorted(descriptors["/mrac/sample"].fields_by_name))
        + ")"
    ]


def test_parser_reads_a_filter():
    """An equality filter on an array of messages parses to its field and literal."""
    path = parse_path('/mrac/event.thresholds[:]{name=="score_on"}.value')
    assert path.segments == (("field", "thresholds"), ("slice",), ("filter", "name", "score_on"), ("field", "value"))


def test_parser_names_what_it_cannot_read():
    """A segment outside the supported syntax raises, naming the rest of the path."""
    with pytest.raises(MessagePathError, match=r"cannot read '\[-1\]'"):
        parse_path("/mrac/sample.theta[-1]")
