"""Which instances an answer rests on (no database: a constructed instance source).

An instance a detector placed in two frames is evidence of a thing whatever the best one's
count; a lone caption mention is not, and is neither counted nor taken for "the X" when a
placed instance of the kind exists."""

from __future__ import annotations

from services.qa.families import primary, read_family, strongest
from services.qa.instances import Instance, Query
from services.qa.parser import parse_question


def _inst(iid: int, label: str, xy: tuple[float, float], obs: int, located: int,
          uavs: list[str], colour: str | None = None) -> Instance:  # fmt: skip
    return Instance(
        id=iid, label=label, position=[xy[0], xy[1], 0.0], radius_m=1.5 if located else 25.0,
        intervals=[[float(iid), float(iid) + obs / 10]], uav_ids=uavs,
        frame_ids=list(range(iid * 100, iid * 100 + obs)), observations=obs, labels=[label],
        attributes={"colour": {colour: obs}} if colour else {}, source="index", located=located,
    )  # fmt: skip


class Source:
    def __init__(self, by_word: dict[str, list[Instance]]) -> None:
        self.by_word = by_word

    def find(self, query: Query) -> list[Instance]:
        word = query.target.entity.label if query.target else ""
        found = list(self.by_word.get(word, []))
        if query.near is not None:
            x, y, r = query.near
            found = [i for i in found if i.distance_m((x, y)) <= r + i.radius_m]
        return found

    def frames(self) -> list:
        return []

    def seen_uavs(self) -> set[str]:
        return {"uav-01", "uav-02", "uav-03"}

    def latest_time(self) -> float | None:
        return 100.0


BIG = _inst(1, "car", (0.0, 0.0), 60, 58, ["uav-01"], "green")
WHITE = _inst(2, "car", (-100.0, 0.0), 14, 14, ["uav-02"], "white")
ERROR = _inst(3, "car", (200.0, 20.0), 1, 0, ["uav-03"], "white")  # one caption mention
TRUCK = _inst(4, "fire truck", (-100.0, -10.0), 6, 6, ["uav-02"], "red")
TRUCK_ERR = _inst(5, "fire truck", (300.0, 0.0), 1, 0, ["uav-03"])


def test_primary_keeps_a_placed_instance_and_drops_a_lone_mention() -> None:
    assert [i.id for i in primary([BIG, WHITE, ERROR])] == [1, 2]
    assert strongest([TRUCK_ERR, TRUCK]).id == TRUCK.id  # first by id, but one caption


def test_count_leaves_out_lone_caption_mentions() -> None:
    src = Source({"car": [BIG, WHITE, ERROR]})
    ans = read_family(parse_question("How many cars did you see?"), src)
    assert ans.count == 2, ans.answer


def test_which_uavs_come_from_the_placed_instance_only() -> None:
    src = Source({"fire truck": [TRUCK_ERR, TRUCK]})
    ans = read_family(parse_question("Which drones saw the fire truck?"), src)
    assert ans.uav_ids == ["uav-02"], ans.answer


def test_relation_reads_the_placed_reference_and_the_smaller_car() -> None:
    # the white car (14 frames) beside the truck is kept although the green one has 60, and
    # "the fire truck" is the placed one, not the lone mention listed first
    src = Source({"car": [BIG, WHITE, ERROR], "fire truck": [TRUCK_ERR, TRUCK]})
    ans = read_family(parse_question("What colour was the car next to the fire truck?"), src)
    assert ans.type == "attribute" and ans.attribute == "white", ans.answer
    near = read_family(parse_question("Which drones saw the car near the fire truck?"), src)
    assert near.uav_ids == ["uav-02"], near.answer
