"""The shared judge: presence exact, where within 50 m, which as a subset, when in a window."""

from __future__ import annotations

import math

import pytest

from services.qa.scoring import accuracy_by_type, judge, position_error_m, summarize

EXPECTED = {
    "yes_no": True,
    "position": [100.0, 200.0],
    "uav_ids": ["uav-01", "uav-02"],
    "time_windows": [[10.0, 30.0], [60.0, 70.0]],
}


def test_yes_no():
    assert judge("yes_no", EXPECTED, {"yes_no": True})
    assert not judge("yes_no", EXPECTED, {"yes_no": False})
    assert not judge("yes_no", EXPECTED, {"yes_no": None})


def test_where_radius_in_xy_only():
    assert judge("where", EXPECTED, {"position": [130.0, 240.0, 999.0]})  # 50 m exactly
    assert not judge("where", EXPECTED, {"position": [131.0, 240.0, 0.0]})
    assert not judge("where", EXPECTED, {"position": None})
    assert judge("where", {"position": None}, {"position": None})
    assert position_error_m([103, 204], [100, 200]) == pytest.approx(5.0)
    assert math.isinf(position_error_m(None, [0, 0]))


def test_which_subset_non_empty():
    assert judge("which", EXPECTED, {"uav_ids": ["uav-02"]})
    assert not judge("which", EXPECTED, {"uav_ids": ["uav-02", "uav-03"]})
    assert not judge("which", EXPECTED, {"uav_ids": []})


def test_when_windows_with_tolerance():
    assert judge("when", EXPECTED, {"time": 65.0})
    assert judge("when", EXPECTED, {"time": 33.0}, when_tolerance_s=5.0)
    assert not judge("when", EXPECTED, {"time": 45.0})
    assert not judge("when", EXPECTED, {"time": None})


def test_accuracy_by_type():
    scores = accuracy_by_type([("yes_no", True), ("yes_no", False), ("where", True)])
    out = summarize(scores)
    assert out["yes_no"]["accuracy"] == 0.5
    assert out["all"]["n"] == 3 and out["all"]["correct"] == 2


def test_unknown_type_is_an_error():
    with pytest.raises(ValueError, match="unknown question type"):
        judge("colour", EXPECTED, {})
