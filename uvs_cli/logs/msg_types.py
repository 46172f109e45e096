"""Type definitions from .msg texts, below both type stores (logs.schemas' stock-based stores
and logs.derived_store's small one): the foxglove_msgs types uvs embeds, and a store of exactly
a given set of definitions."""

from __future__ import annotations

from importlib import resources

from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.msg import get_types_from_msg


def foxglove_msgs(ros1: bool) -> dict:
    """foxglove_msgs ImageAnnotations and its parts, from the embedded .msg texts: the current
    definitions (Foxglove schemas 2.1: a root ``timestamp`` and ``metadata`` key-value lists on
    the message and on each annotation), so that a bag played against the current foxglove_msgs
    package has the types it expects."""
    types: dict = {}
    folder = resources.files("uvs_cli.logs").joinpath("msgs")
    for name in ("Color", "Point2", "KeyValuePair", "CircleAnnotation", "PointsAnnotation", "TextAnnotation",
                 "ImageAnnotations"):
        text = folder.joinpath(f"foxglove_msgs_{name}.msg").read_text()
        if ros1:
            text = text.replace("builtin_interfaces/Time", "time")
        types.update(get_types_from_msg(text, f"foxglove_msgs/msg/{name}"))
    return types


def referenced(types: dict) -> set[str]:
    """The type names the fields of ``types`` refer to (through arrays and sequences too)."""
    out: set[str] = set()

    def walk(desc: tuple) -> None:
        kind, detail = desc
        if kind == Nodetype.NAME:
            out.add(detail)
        elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            walk(detail[0])

    for _, fields in types.values():
        for _, desc in fields:
            walk(desc)
    return out


def self_contained(types: dict):
    """A store of exactly ``types`` when they define everything they refer to (what a
    recorder writes: the message and each dependency), else None. Building the stock ROS
    store costs ~0.1 s (rosbags builds it from every older distribution's module), once per
    process: for most logs it is not needed."""
    ts = get_typestore(Stores.EMPTY)
    known = set(ts.fielddefs)
    if not referenced(types) <= known | set(types):
        return None
    if any(k in known and ts.fielddefs[k] != v for k, v in types.items()):
        return None
    ts.register({k: v for k, v in types.items() if k not in known})
    return ts
