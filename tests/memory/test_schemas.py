"""MemoryFilter: validation, intersection and the expression text (pure, no Milvus)."""

from __future__ import annotations

import math

import pytest

from services.errors import InvalidInput
from services.memory.schemas import NEVER, MemoryFilter, MemoryRecord, merge_filters, quote


def test_empty_filter_is_no_restriction() -> None:
    assert MemoryFilter().to_expr() == ""
    assert MemoryFilter().is_empty()


def test_expression_combines_all_parts() -> None:
    f = MemoryFilter(uav_ids=["u1", "u2"], time_window=(1.5, 9), max_round=3, rounds=[2, 1])
    expr = f.to_expr()
    assert '(uav_id in ["u1", "u2"])' in expr
    assert "(time >= 1.5 and time <= 9.0)" in expr
    assert "(round <= 3)" in expr
    assert "(round in [1, 2])" in expr


def test_quote_escapes_quotes_and_backslashes() -> None:
    assert quote('a"b') == '"a\\"b"'
    assert quote("e\\f") == '"e\\\\f"'
    assert quote("ü") == '"ü"'


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"time_window": (5.0, 1.0)}, "time_window"),
        ({"time_window": (math.nan, 1.0)}, "time_window"),
        ({"time_window": (0.0, math.inf)}, "time_window"),
        ({"time_window": (1.0,)}, "time_window"),
        ({"max_round": -1}, "max_round"),
        ({"max_round": 1.5}, "max_round"),
        ({"rounds": [True]}, "rounds"),
        ({"uav_ids": "uav-01"}, "uav_ids"),
    ],
)
def test_bad_filters_name_the_field(kwargs, field) -> None:
    with pytest.raises(InvalidInput) as err:
        MemoryFilter(**kwargs)
    assert err.value.details == {"field": field}
    assert field in err.value.message


def test_merge_intersects() -> None:
    a = MemoryFilter(uav_ids=["u1", "u2"], time_window=(0, 10), max_round=4)
    b = MemoryFilter(uav_ids=["u2", "u3"], time_window=(5, 20), max_round=2, rounds=[1, 2])
    m = a.merge(b)
    assert m.uav_ids == ("u2",)
    assert m.time_window == (5.0, 10.0)
    assert m.max_round == 2
    assert m.rounds == (1, 2)
    assert a.merge(None) is a


def test_merge_of_disjoint_windows_matches_nothing() -> None:
    m = MemoryFilter(time_window=(0, 1)).merge(MemoryFilter(time_window=(2, 3)))
    assert m.to_expr() == NEVER


def test_merge_filters_skips_none() -> None:
    assert merge_filters(None, None) is None
    f = MemoryFilter(max_round=1)
    assert merge_filters(None, f) is f


def test_record_from_pose_checks_length() -> None:
    with pytest.raises(InvalidInput, match="pose"):
        MemoryRecord.from_pose(
            id=1, uav_id="u", round=0, frame_index=0, time=0.0, pose=[1, 2, 3],
            caption="c", embedding=[0.0, 1.0],
        )  # fmt: skip
    r = MemoryRecord.from_pose(
        id=1, uav_id="u", round=0, frame_index=0, time=0.0, pose=[1, 2, 3, 4, 5, 6],
        caption="c", embedding=[0.0, 1.0],
    )  # fmt: skip
    assert r.position == [1.0, 2.0, 3.0] and r.pose[-1] == 6.0
