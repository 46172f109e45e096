"""Damping gains that violate (31) by a wide margin, on rendered images (issue 6, "Must show").

The control law (30) depends on k1, k2, k3 only; (31) asks the damping gains kω21, kω31, kω32,
and so k2 and k3, to be large enough for the cross terms of K·A (a12, a13, a23) to be dominated.
With kω31, kω32 some 150–600 times below their bounds, k3 = 3 instead of 843: the rotation about
the optical axis, which A makes nearly invisible in q̄_v3, is barely corrected, and the camera
ends the configured 10 s degrees away from the goal, where the compliant gains reach it.
(The same law with k33 raised to 843 would violate (31) just as much and converge as well: (31)
is a sufficient condition on the split of k3, what matters in the loop is k3 itself.)
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest
import yaml

from uvs_cli.config import load_config
from uvs_cli.sim.study import approach_run
from uvs_cli.workers import forkserver_context

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "fixtures" / "configs" / "approach.yaml"
VIOLATING = {"k11": 1.0, "k22": 1.0, "k33": 1.0, "k21": 1.0e-5, "k31": 1.0, "k32": 1.0}


def _violating_config(tmp: Path) -> Path:
    doc = yaml.safe_load(CONFIG.read_text())
    doc["target"] = str((CONFIG.parent / doc["target"]).resolve())
    doc["gains"]["rotation"] = dict(VIOLATING)
    p = tmp / "violating.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


@pytest.mark.slow
def test_gains_violating_31_converge_much_worse(tmp_path):
    bad_cfg = _violating_config(tmp_path)
    conds = load_config(bad_cfg, allow_unsafe_gains=True).gains.conditions
    assert all(c.lower_bound > 50 * c.value for c in conds), conds  # a wide margin, every one
    assert load_config(CONFIG).gains.safe
    with ProcessPoolExecutor(2, mp_context=forkserver_context()) as ex:
        good_f = ex.submit(approach_run, str(CONFIG), str(tmp_path / "good.mcap"))
        bad_f = ex.submit(approach_run, str(bad_cfg), str(tmp_path / "bad.mcap"), True)
        good, bad = good_f.result(), bad_f.result()
    print(f"\n(31) satisfied: {good[0]:.3f} deg {good[1] * 1000:.2f} mm; "
          f"violated: {bad[0]:.3f} deg {bad[1] * 1000:.2f} mm after 10 s")
    assert good[2] == good[3] and bad[2] == bad[3]  # both saw the rig the whole time
    assert good[0] <= 0.2 and good[1] <= 0.003
    assert bad[0] > 1.0 and bad[0] > 10 * good[0]
    assert bad[1] > 0.01 and bad[1] > 5 * good[1]
