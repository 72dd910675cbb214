"""Foxglove message paths checked against protobuf schemas: :func:`path_problem`.

A message path (Foxglove's syntax) names a topic and then fields: ``/mrac/sample.theta[1]``,
``/mrac/limits.score_on``, ``/topic.items[:]{name=="x"}.value``. This module parses the part
of the syntax the project's layout uses (fields, indexes, ``[:]``, equality filters) and
resolves it against a message descriptor (what the schema allows) and against a decoded
message (that the log holds a value there). Anything else in a path is reported, not
guessed at: a layout that names a path this check cannot read fails it.
"""

from __future__ import annotations

import re
from typing import Any

import attrs
from google.protobuf.descriptor import Descriptor, FieldDescriptor

from ..errors import MracTelemetryError

_TOPIC = re.compile(r"/[A-Za-z0-9_/]*[A-Za-z0-9_]")
_FIELD = re.compile(r"\.([A-Za-z_][A-Za-z0-9_]*)")
_INDEX = re.compile(r"\[(\d+)\]")
_SLICE = re.compile(r"\[:\]")
_FILTER = re.compile(r"\{([A-Za-z_][A-Za-z0-9_]*)==(\"[^\"]*\"|-?\d+(?:\.\d+)?|true|false)\}")

_NUMERIC = frozenset(
    {
        FieldDescriptor.TYPE_DOUBLE,
        FieldDescriptor.TYPE_FLOAT,
        FieldDescriptor.TYPE_INT64,
        FieldDescriptor.TYPE_UINT64,
        FieldDescriptor.TYPE_INT32,
        FieldDescriptor.TYPE_UINT32,
        FieldDescriptor.TYPE_FIXED64,
        FieldDescriptor.TYPE_FIXED32,
        FieldDescriptor.TYPE_SFIXED64,
        FieldDescriptor.TYPE_SFIXED32,
        FieldDescriptor.TYPE_SINT64,
        FieldDescriptor.TYPE_SINT32,
        FieldDescriptor.TYPE_BOOL,
        FieldDescriptor.TYPE_ENUM,
    }
)
WANTS = ("number", "scalar", "message", "topic")


class MessagePathError(MracTelemetryError, ValueError):
    """A message path this module cannot parse."""


@attrs.frozen
class MessagePath:
    """A parsed path: the topic and its segments, each ("field", name), ("index", i), ("slice",) or
    ("filter", name, literal)."""

    topic: str
    segments: tuple[tuple, ...]


def parse_path(text: str) -> MessagePath:
    """The topic and segments of ``text``; MessagePathError naming the first character not understood."""
    match = _TOPIC.match(text)
    if match is None:
        raise MessagePathError(f"message path {text!r} does not start with a topic (/name)")
    pos = match.end()
    segments = []
    while pos < len(text):
        for kind, pattern in (("field", _FIELD), ("index", _INDEX), ("slice", _SLICE), ("filter", _FILTER)):
            m = pattern.match(text, pos)
            if m is not None:
                if kind == "field":
                    segments.append(("field", m.group(1)))
                elif kind == "index":
                    segments.append(("index", int(m.group(1))))
                elif kind == "slice":
                    segments.append(("slice",))
                else:
                    segments.append(("filter", m.group(1), _literal(m.group(2))))
                pos = m.end()
                break
        else:
            raise MessagePathError(f"message path {text!r}: cannot read {text[pos:]!r} (at character {pos})")
    return MessagePath(match.group(0), tuple(segments))


def _literal(text: str) -> Any:
    if text.startswith('"'):
        return text[1:-1]
    if text in ("true", "false"):
        return text == "true"
    return float(text) if "." in text else int(text)


def resolve(path: MessagePath, descriptor: Descriptor) -> tuple[str, FieldDescriptor | None]:
    """What ``path`` names in messages of ``descriptor``: ("number" | "scalar" | "message" | "array", field).

    MessagePathError when a field is not in the schema or a segment does not fit what it follows.
    """
    current: Descriptor | None = descriptor
    field: FieldDescriptor | None = None
    pending_array = False  # a repeated field not yet indexed
    for segment in path.segments:
        if segment[0] == "field":
            if pending_array:
                raise MessagePathError(f"{_where(path)}: .{segment[1]} follows an array that is not indexed")
            if current is None:
                raise MessagePathError(f"{_where(path)}: .{segment[1]} follows a value that is not a message")
            if segment[1] not in current.fields_by_name:
                known = ", ".join(sorted(current.fields_by_name))
                raise MessagePathError(f"{_where(path)}: {current.full_name} has no field {segment[1]!r} ({known})")
            field = current.fields_by_name[segment[1]]
            current = field.message_type
            pending_array = field.is_repeated
        elif segment[0] in ("index", "slice"):
            if not pending_array:
                raise MessagePathError(f"{_where(path)}: an index follows a value that is not an array")
            pending_array = segment[0] == "slice"
            if segment[0] == "slice":
                pending_array = False  # the slice's elements: each is the element type
        else:  # filter: on the message the path is at (or each element of a sliced array)
            if current is None or segment[1] not in current.fields_by_name:
                raise MessagePathError(f"{_where(path)}: the filter names {segment[1]!r}, not a field there")
    if pending_array:
        return "array", field
    if field is None or current is not None:
        return "message", field
    return ("number" if field.type in _NUMERIC else "scalar"), field


def _where(path: MessagePath) -> str:
    return f"message path {path.topic}{''.join(_text(s) for s in path.segments)}"


def _text(segment: tuple) -> str:
    if segment[0] == "field":
        return f".{segment[1]}"
    if segment[0] == "index":
        return f"[{segment[1]}]"
    if segment[0] == "slice":
        return "[:]"
    return f"{{{segment[1]}=={segment[2]!r}}}"


def values(path: MessagePath, message) -> list[Any]:
    """The values ``path`` picks from a decoded message (empty when the message holds none there).

    An optional field that is not set holds no value (Foxglove plots nothing for it).
    """
    items = [message]
    for segment in path.segments:
        picked = []
        for item in items:
            if segment[0] == "field":
                name = segment[1]
                field = item.DESCRIPTOR.fields_by_name[name]
                if not field.is_repeated and field.has_presence and not item.HasField(name):
                    continue
                picked.append(getattr(item, name))
            elif segment[0] == "index":
                if segment[1] < len(item):
                    picked.append(item[segment[1]])
            elif segment[0] == "slice":
                picked.extend(item)
            elif getattr(item, segment[1]) == segment[2]:
                picked.append(item)
        items = picked
    return items


def path_problem(text: str, want: str, descriptors: dict[str, Descriptor], first: dict[str, Any]) -> str | None:
    """Why the message path ``text`` does not give a ``want`` (:data:`WANTS`) in a log, or None when it does.

    ``descriptors``: topic -> message descriptor of the log's channels (from their schemas);
    ``first``: topic -> a decoded message of that topic from the log (the value check).
    """
    if want not in WANTS:
        return f"{text!r}: {want}"
    try:
        path = parse_path(text)
    except MessagePathError as exc:
        return str(exc)
    if path.topic not in descriptors:
        return f"message path {text!r}: the log has no topic {path.topic} (it has {', '.join(sorted(descriptors))})"
    if want == "topic":
        return None if not path.segments else f"{text!r}: a topic is expected, not a field path"
    try:
        found, _ = resolve(path, descriptors[path.topic])
    except MessagePathError as exc:
        return str(exc)
    if want == "number" and found != "number":
        return f"message path {text!r} names a {found}, not a number a plot can draw"
    if want == "scalar" and found not in ("number", "scalar"):
        return f"message path {text!r} names a {found}, not a value a state transition can show"
    if want == "message" and found != "message":
        return f"message path {text!r} names a {found}, not a message"
    if path.topic not in first:
        return f"message path {text!r}: the log holds no message on {path.topic}"
    if want != "message" and not values(path, first[path.topic]):
        return f"message path {text!r}: the first message on {path.topic} holds no value there"
    return None
