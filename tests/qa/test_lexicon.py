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


def test_open_vocabulary_without_the_simulator():
    """No class table: states are attributes, unknown nouns are free text, typos are fixed."""
    import ast
    from pathlib import Path

    import services

    for path in Path(services.__file__).parent.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = (
                [a.name for a in getattr(node, "names", [])] if isinstance(node, ast.Import) else []
            )
            if isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            assert not any(n.split(".")[0] == "simulator" for n in names), path
    lex = default_lexicon()
    mention = lex.mentions("a stranded car")[0]
    assert (mention.entity.label, mention.attributes) == ("car", ("stranded",))
    assert grade("Is there a stranded car?", "An abandoned car by the kerb") == "strong"
    assert grade("Is there a stranded car?", "A black car by the kerb") is None
    assert grade("Any injured people?", "A wounded person on the road") == "strong"
    assert grade("Is there a pickup?", "A pickup truck on the road") == "strong"
    assert grade("Is there a scooter?", "An electric scooter on the path") == "strong"
    assert grade("Is there a windmill?", "A windmill beside a field") == "strong"
    assert grade("Is there an ambulanse?", "An ambulance at the junction") == "strong"
    mention = lex.mentions("a purple car")[0]
    target = parse_question("Is there a purple car?")
    assert matches(target.entity, target.colour, mention) == "strong"


def test_singular():
    assert [singular(w) for w in ("buses", "people", "trucks", "batteries", "bus")] == [
        "bus", "person", "truck", "battery", "bus",
    ]  # fmt: skip


def test_mentions_are_remembered_per_text_and_forgotten_on_add():
    """The per-text memory of ``Lexicon.mentions`` returns what a fresh scan finds, a list the
    caller may change, and is cleared when an entity is added (a new phrase can match)."""
    from services.qa.lexicon import Entity, Lexicon

    lex = Lexicon()
    for ent in default_lexicon().entities:
        lex.add(ent)
    texts = ["A blue sedan parked, no pedestrians", "Two fire engines at a junction", "a zorb"]
    first = [lex.mentions(t) for t in texts]
    assert first == [lex._scan(t) for t in texts]
    first[0].clear()  # the caller's copy
    assert lex.mentions(texts[0]) == lex._scan(texts[0]) != []
    assert lex.mentions("a zorb") == []
    lex.add(Entity("zorb", "object"))
    assert [m.entity.label for m in lex.mentions("a zorb")] == ["zorb"]
