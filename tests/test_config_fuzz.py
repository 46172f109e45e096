"""Any YAML value at any key of a valid config (or target file) either loads or is a ConfigError
(TargetError) — exit 2, one line naming the file: never another exception, which the CLI would
call a bug."""

from __future__ import annotations

import copy
import tempfile
from pathlib import Path

import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from uvs_cli.config import load_config
from uvs_cli.errors import UvsError
from uvs_cli.vision.target import load_target

ROOT = Path(__file__).resolve().parents[1]
BASE = yaml.safe_load((ROOT / "fixtures" / "configs" / "approach.yaml").read_text())
BASE["target"] = str(ROOT / "fixtures" / "targets" / "two_face_charuco.yaml")

scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8))
keys = st.one_of(st.text(max_size=6), st.integers(-3, 3), st.booleans())  # YAML keys need not be strings
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(keys, inner, max_size=3)),
                      max_leaves=6)


def _paths(doc, prefix=()):
    """Every key path of the document (nested mappings and list items)."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield prefix + (k,)
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield prefix + (i,)
            yield from _paths(v, prefix + (i,))


PATHS = sorted(_paths(BASE), key=str)


@settings(max_examples=300, deadline=None)
@given(path=st.sampled_from(PATHS), value=values, delete=st.booleans())
def test_any_value_anywhere_loads_or_is_a_config_error(path, value, delete):
    doc = copy.deepcopy(BASE)
    parent = doc
    for k in path[:-1]:
        parent = parent[k]
    if delete and isinstance(parent, dict):
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    with tempfile.TemporaryDirectory() as d:
        cfg = Path(d) / "c.yaml"
        cfg.write_text(yaml.safe_dump(doc))
        try:
            load_config(cfg)
        except UvsError as exc:
            assert str(cfg) in str(exc) and "\n" not in str(exc).strip()


TARGETS = {name: yaml.safe_load((ROOT / "fixtures" / "targets" / name).read_text())
           for name in ("two_face_charuco.yaml", "box_points.yaml")}
TARGET_PATHS = [(name, p) for name, doc in TARGETS.items() for p in sorted(_paths(doc), key=str)]


@settings(max_examples=300, deadline=None)
@given(where=st.sampled_from(TARGET_PATHS), value=values, delete=st.booleans())
def test_any_value_anywhere_in_a_target_loads_or_is_a_target_error(where, value, delete):
    name, path = where
    doc = copy.deepcopy(TARGETS[name])
    parent = doc
    for k in path[:-1]:
        parent = parent[k]
    if delete and isinstance(parent, dict):
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    with tempfile.TemporaryDirectory() as d:
        target = Path(d) / name
        target.write_text(yaml.safe_dump(doc))
        try:
            load_target(target)
        except UvsError as exc:
            assert str(target) in str(exc) and "\n" not in str(exc).strip()


from uvs_cli.compare.study import load_study  # noqa: E402
from uvs_cli.config import load_bounds_file  # noqa: E402

OTHERS = {"study": (ROOT / "fixtures" / "compare" / "tiny.yaml", load_study),
          "bounds": (ROOT / "fixtures" / "bounds" / "bounds.yaml", load_bounds_file)}
OTHER_DOCS = {k: yaml.safe_load(p.read_text()) for k, (p, _) in OTHERS.items()}
OTHER_PATHS = [(k, p) for k, doc in OTHER_DOCS.items() for p in sorted(_paths(doc), key=str)]


@settings(max_examples=300, deadline=None)
@given(where=st.sampled_from(OTHER_PATHS), value=values, delete=st.booleans())
def test_any_value_anywhere_in_a_study_or_bounds_file_loads_or_is_an_error(where, value, delete):
    kind, path = where
    doc = copy.deepcopy(OTHER_DOCS[kind])
    parent = doc
    for k in path[:-1]:
        parent = parent[k]
    if delete and isinstance(parent, dict):
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / f"{kind}.yaml"
        f.write_text(yaml.safe_dump(doc))
        try:
            OTHERS[kind][1](f)
        except UvsError as exc:
            assert f.name in str(exc) and "\n" not in str(exc).strip()
