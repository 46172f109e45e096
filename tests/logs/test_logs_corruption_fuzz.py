"""Random damage (bit flips, cuts, zeroed or spliced blocks) to the shipped MCAP and ROS 1 logs:
reading never raises anything but a one-line LogError, whatever survives comes out, and the
damage is said in a warning or an error. Seeded, so every run draws the same damage."""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from uvs_cli.errors import UvsError
from uvs_cli.logs.reader import open_log

LOGS = Path(__file__).resolve().parents[2] / "fixtures" / "logs"
TOPIC = "/camera/image_raw/compressed"  # the camera of every shipped log


def _damage(src: bytes, rng: random.Random) -> bytes:
    b = bytearray(src)
    mode = rng.choice(["flip", "cut", "zero", "splice"])
    if mode == "flip":
        for _ in range(rng.randint(1, 20)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
    elif mode == "cut":
        del b[rng.randrange(len(b)):]
    elif mode == "zero":
        i = rng.randrange(len(b))
        b[i:i + 4096] = bytes(len(b[i:i + 4096]))
    else:
        i, j = rng.randrange(len(b)), rng.randrange(len(b))
        b[i:i + 64] = src[j:j + 64]
    return bytes(b)


# the Foxglove MCAP and the ROS 1 bag: CI's slow set
@pytest.mark.parametrize("name", ["faults.mcap", pytest.param("approach_foxglove.mcap", marks=pytest.mark.slow),
                                  pytest.param("approach.bag", marks=pytest.mark.slow)])
def test_random_damage_is_read_as_far_as_it_goes_or_refused_in_one_line(tmp_path, name):
    src = (LOGS / name).read_bytes()
    rng = random.Random(name)
    path = tmp_path / name
    outcomes: set[str] = set()
    for _ in range(100):
        path.write_bytes(_damage(src, rng))
        try:
            reader = open_log(path)
            reader.topics()
            sum(1 for _ in reader.iter_raw())
            reader.choose_topic(TOPIC)
            reader.find_raw(TOPIC, "last")
            sum(1 for _ in reader.iter_frames(TOPIC))  # bad frames get a status, never raise
            outcomes.add("warned" if reader.warnings else "read")
        except UvsError as exc:
            assert "\n" not in str(exc) and str(path) in str(exc)
            outcomes.add("refused")
    assert "warned" in outcomes, outcomes  # the draw reaches the salvage, not only refusals
