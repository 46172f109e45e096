"""Statuses and modes are StrEnums: whatever writes them must see their plain values."""

import csv
import io
import json

import pytest

from uvs_cli.status import (BatchStatus, DesiredKind, Estimator, LostReason, PointState, Status,
                            TargetKindName, lost_status)

ALL = [m for cls in (Status, LostReason, PointState, Estimator, TargetKindName, DesiredKind, BatchStatus)
       for m in cls]


@pytest.mark.parametrize("member", ALL, ids=str)
def test_a_member_is_its_value_wherever_it_is_written(member):
    value = member.value
    assert type(value) is str
    assert member == value and hash(member) == hash(value)
    assert str(member) == value and f"{member}" == value and f"{member:>30}" == f"{value:>30}"
    assert "%s" % member == value
    assert json.dumps({member: [member]}) == json.dumps({value: [value]})
    buf = io.StringIO()
    csv.writer(buf).writerow([member])
    assert buf.getvalue().strip() == value
    assert member.encode() == value.encode()       # what the MCAP and CDR writers write


def test_every_lost_reason_has_its_status():
    assert [lost_status(r) for r in LostReason] == [Status("lost_" + r.value) for r in LostReason]
    with pytest.raises(ValueError):
        lost_status("no_such_reason")



def test_the_statuses_the_specification_names_exist():
    # SPEC §8: ServoState.status is ok, or no_target, degenerate_vanishing_points, bad_image, gap, ...
    for name in ("ok", "no_target", "degenerate_vanishing_points", "bad_image", "gap"):
        assert Status(name) == name


def test_every_reason_a_dot_is_lost_has_its_status():
    from uvs_cli.vision.dots import REASONS

    assert [lost_status(r) for r in REASONS] == [Status("lost_" + r) for r in REASONS]
