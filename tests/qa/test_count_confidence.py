"""A count's raw confidence says how close the count is to flipping: a clean count of well
placed instances scores above one resting on a weakly placed instance, one with an uncounted
instance seen several times beside it (a near miss), and one counting an instance most of
whose sightings name another kind (a taxi some captions call "a car")."""

from __future__ import annotations

from dataclasses import replace

from services.qa import confidence as conf
from services.qa.families import read_family
from services.qa.parser import parse_question
from tests.qa.test_instance_support import BIG, WHITE, Source, _inst


def _count(found: list) -> tuple[int | None, float]:
    ans = read_family(parse_question("How many cars did you see?"), Source({"car": found}))
    assert ans.type == "count", ans.answer
    return ans.count, float(ans.confidence or 0.0)


def test_a_clean_count_scores_above_a_weakly_placed_one() -> None:
    n, clean = _count([BIG, WHITE])
    weak = _inst(6, "car", (300.0, 0.0), 3, 1, ["uav-03"])  # 3 sightings, one placed
    n2, shaky = _count([BIG, WHITE, weak])
    assert (n, n2) == (2, 3)
    assert clean > 0.9 and shaky < 0.6 * clean, (clean, shaky)


def test_a_near_miss_lowers_the_score() -> None:
    _, clean = _count([BIG, WHITE])
    unplaced = _inst(7, "car", (400.0, 0.0), 8, 0, ["uav-03"])  # seen 8x, never placed
    n, near = _count([BIG, WHITE, unplaced])
    assert n == 2 and near < 0.7 * clean, (clean, near)
    lone = _inst(8, "car", (500.0, 0.0), 1, 0, ["uav-03"])  # a lone caption error: no doubt
    assert _count([BIG, WHITE, lone])[1] == clean


def test_an_instance_mostly_named_another_kind_is_not_counted() -> None:
    _, clean = _count([BIG, WHITE])
    taxi = replace(_inst(9, "taxi", (600.0, 0.0), 40, 40, ["uav-02"]), labels=["taxi", "car"])
    n, other = _count([BIG, WHITE, taxi])
    assert n == 2 and other < clean, (clean, other)
    # a more general name is not another kind: a car mostly called "vehicle" is a car
    van = replace(_inst(10, "vehicle", (700.0, 0.0), 30, 30, ["uav-02"]), labels=["vehicle", "car"])
    assert _count([BIG, WHITE, van])[0] == 3


def test_the_detectors_word_in_most_sightings_decides_the_kind() -> None:
    # a bicycle a captioner kept calling a scooter, boxed as a bicycle in every sighting
    bike = replace(
        _inst(11, "scooter", (50.0, 50.0), 6, 6, ["uav-01"]),
        labels=["scooter"], attributes={"detector": {"bicycle": 6}},
    )  # fmt: skip
    real = replace(_inst(12, "scooter", (90.0, 50.0), 40, 40, ["uav-02"]), labels=["scooter"])
    src = Source({"scooter": [real, bike]})
    ans = read_family(parse_question("How many scooters did you see?"), src)
    assert ans.count == 1, ans.answer
    bike_once = replace(bike, attributes={"detector": {"bicycle": 2}})  # 2 of 6: a minority
    src = Source({"scooter": [real, bike_once]})
    assert read_family(parse_question("How many scooters did you see?"), src).count == 2


def test_no_instance_is_absence_not_a_count() -> None:
    src = Source({})
    assert conf.count([], [], src) == conf.absent(src) * 0.8


def test_a_few_views_of_a_better_seen_object_under_another_name_are_not_counted() -> None:
    # a bicycle seen 173 times; in 9 other frames the detector and captioner called it an
    # e-scooter, at the same spot: that is the bicycle misnamed, not a second scooter
    real = replace(_inst(12, "scooter", (90.0, 50.0), 150, 150, ["uav-02"]), labels=["scooter"])
    bike = _inst(13, "bicycle", (45.0, -74.0), 173, 170, ["uav-01"])
    ghost = replace(_inst(14, "scooter", (45.5, -74.2), 9, 9, ["uav-03"]), frame_ids=list(range(9)))
    question = parse_question("How many scooters did you see?")
    src = Source({"scooter": [real, ghost], "": [real, bike, ghost]})
    assert read_family(question, src).count == 1
    # seen in one frame with the bicycle: two objects, both counted
    seen_together = replace(ghost, frame_ids=[*ghost.frame_ids, bike.frame_ids[0]])
    src = Source({"scooter": [real, seen_together], "": [real, bike, seen_together]})
    assert read_family(question, src).count == 2
