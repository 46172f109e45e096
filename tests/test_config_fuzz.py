"""Any YAML value at any key of a shipped config, target, compare study or bounds file either
loads or is a UvsError — exit 2, one line naming the file: never another exception, which the
CLI would call a bug."""

from __future__ import annotations

import copy
import tempfile
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from uvs_cli.compare.study import load_study
from uvs_cli.config import load_bounds_file, load_config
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


def _doc(rel: str) -> dict:
    return yaml.safe_load((ROOT / "fixtures" / rel).read_text())


# name -> (the shipped document, its loader, whether messages give the whole path or the name)
FILES = {
    "config.yaml": (BASE, load_config, True),
    "two_face_charuco.yaml": (_doc("targets/two_face_charuco.yaml"), load_target, True),
    "box_points.yaml": (_doc("targets/box_points.yaml"), load_target, True),
    "study.yaml": (_doc("compare/tiny.yaml"), load_study, False),
    "bounds.yaml": (_doc("bounds/bounds.yaml"), load_bounds_file, True),
}
PATHS = {name: sorted(_paths(doc), key=str) for name, (doc, _, _) in FILES.items()}


# the study and points-target files: CI's slow set (300 examples each)
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in ("study.yaml", "box_points.yaml")
                                  else n for n in FILES])
@settings(max_examples=300, deadline=None)
@given(data=st.data(), value=values, op=st.sampled_from(["set", "delete", "add"]), new_key=keys)
def test_any_value_anywhere_in_a_shipped_file_loads_or_is_one_line_naming_it(name, data, value, op, new_key):
    base, load, whole_path = FILES[name]
    path = data.draw(st.sampled_from(PATHS[name]), label="key path")
    doc = copy.deepcopy(base)
    parent = doc
    for k in path[:-1]:
        parent = parent[k]
    if op == "delete" and isinstance(parent, dict):
        del parent[path[-1]]
    elif op == "add" and isinstance(parent, dict):
        parent[new_key] = value  # an extra key, of any type YAML allows, beside the real ones
    else:
        parent[path[-1]] = value
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / name
        f.write_text(yaml.safe_dump(doc))
        try:
            load(f)
        except UvsError as exc:
            assert (str(f) if whole_path else f.name) in str(exc) and "\n" not in str(exc).strip()
