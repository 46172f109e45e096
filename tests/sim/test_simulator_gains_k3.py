"""(31) is sufficient, not necessary: the loop feels k1, k2, k3 of (30), not how k3 is split.

Same violating damping gains as test_simulator_gains.py (kω21, kω31, kω32 far below their (31)
bounds), but k33 raised so that k3 equals the compliant config's k3: the camera reaches the goal.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from uvs_cli.config import load_config
from uvs_cli.sim.study import approach_run

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "fixtures" / "configs" / "approach.yaml"


@pytest.mark.slow
def test_violating_split_with_the_compliant_k3_still_converges(tmp_path):
    safe = load_config(CONFIG).controller_config().gains
    doc = yaml.safe_load(CONFIG.read_text())
    doc["target"] = str((CONFIG.parent / doc["target"]).resolve())
    rot = {"k11": safe.k11, "k22": safe.k22, "k21": 1.0e-5, "k31": 1.0, "k32": 1.0}
    rot["k33"] = safe.k3 - rot["k31"] - rot["k32"]
    doc["gains"]["rotation"] = rot
    cfg = tmp_path / "split.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    loaded = load_config(cfg, allow_unsafe_gains=True)
    assert not loaded.gains.safe
    assert abs(loaded.controller_config().gains.k3 - safe.k3) < 1e-9
    final_deg, final_m, seen, frames = approach_run(str(cfg), str(tmp_path / "out.mcap"), True)
    assert seen == frames
    assert final_deg <= 0.2 and final_m <= 0.003
