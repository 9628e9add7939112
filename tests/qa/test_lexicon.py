"""Caption matching: synonyms, plurals, colours, negation, generic words, simulator classes."""

from __future__ import annotations

from services.qa.lexicon import default_lexicon, matches, singular
from services.qa.parser import parse_question
from services.qa.reader import _caption_grade


def grade(question: str, caption: str) -> str | None:
    return _caption_grade(parse_question(question), caption, default_lexicon())


def test_colour_aware():
    assert grade("Is there a blue car?", "A blue sedan on the road") == "strong"
    assert grade("Is there a blue car?", "A green car on the road") is None
    assert grade("Is there a blue car?", "A car on the road") == "weak"
    assert grade("Is there a blue car?", "A blue vehicle turning left") == "strong"


def test_synonyms_plurals_and_parents():
    assert grade("Is there a fire truck?", "Two fire engines at a junction") == "strong"
    assert grade("Is there a truck?", "A fire truck at a junction") == "strong"
    assert grade("Are there people?", "A pedestrian crossing") == "strong"
    assert grade("Is there a vehicle?", "A motorbike parked") == "strong"
    assert grade("Is there a fire?", "A fire truck parked") is None  # longest match wins


def test_negation():
    assert grade("Are there pedestrians?", "An empty road, no pedestrians") is None
    assert grade("Is there a car?", "no people, a car waits") == "strong"


def test_simulator_classes_are_known():
    lex = default_lexicon()
    labels = {e.label for e in lex.entities}
    for label in ("traffic cone", "injured person", "stranded car", "basketball court"):
        assert label in labels
    mention = lex.mentions("a purple car")[0]
    target = parse_question("Is there a purple car?")
    assert matches(target.entity, target.colour, mention) == "strong"


def test_singular():
    assert [singular(w) for w in ("buses", "people", "trucks", "batteries", "bus")] == [
        "bus", "person", "truck", "battery", "bus",
    ]  # fmt: skip
