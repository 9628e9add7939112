"""Mentions from captions and detector labels (the real spaCy tagger; no database)."""

from __future__ import annotations

from services.objects.extract import detection_mentions, extract_captions, split_label


def _phrases(caption: str) -> list[tuple[str, dict[str, list[str]]]]:
    return [(m.phrase, m.attributes) for m in extract_captions([caption])[0]]


def test_noun_phrases_with_attributes_and_no_class_list() -> None:
    assert _phrases("A red fire truck parked at an intersection.") == [
        ("fire truck", {"colour": ["red"], "state": ["parked"], "relation": ["at intersection"]}),
        ("intersection", {}),
    ]
    got = dict(_phrases("A grey pickup and a small scooter next to a burning car."))
    assert got == {"pickup": {"colour": ["grey"]}, "scooter": {"size": ["small"]},
                   "car": {"state": ["burning"]}}  # fmt: skip
    assert _phrases("The car is dark blue.") == [("car", {"colour": ["dark blue"]})]
    assert [p for p, _ in _phrases("A multi-lane road with a two-storey building.")] == [
        "road",
        "building",
    ]


def test_negation_quantity_repetition_and_picture_nouns() -> None:
    assert _phrases("There are no cars or trucks here.") == []
    assert [p for p, _ in _phrases("Empty road with buildings, no vehicles or people.")] == [
        "road",
        "building",
    ]
    assert [p for p, _ in _phrases("Two pedestrians walking past a statue.")] == [
        "pedestrian",
        "pedestrian",
        "statue",
    ]
    assert [
        p for p, _ in _phrases("Aerial view of a stretch of highway. A car on the highway.")
    ] == [
        "highway",
        "car",
    ]


def test_detector_labels() -> None:
    assert split_label("dark green pickup_truck") == ("pickup truck", {"colour": ["dark green"]})
    (m,) = detection_mentions([{"label": "Blue Cars", "position": [1.0, 2.0, 0.0], "score": 0.5}])
    assert (m.phrase, m.attributes, m.position, m.source) == (
        "car",
        {"colour": ["blue"]},
        (1.0, 2.0, 0.0),
        "detection",
    )
    assert detection_mentions([{"label": "car"}]) == []  # no ground position: not placed


def test_tag_memo_tags_settled_captions_like_spacy() -> None:
    """Captions whose every token spaCy tagged alike often enough skip the tagger and give
    the same mentions; a word tagged two ways is decided by its neighbours."""
    from services.objects import extract

    templates = [
        "A {c} car parked above the {p}.", "The {c} bus is above a {p}.",
        "Seen from above, a {c} van near the {p}.", "A {c} taxi waits at the {p}.",
    ]  # fmt: skip
    colours, places = ["red", "blue", "white", "grey"], ["bridge", "school", "road", "park"]
    # every held-out caption combines words of learnt ones: a colour and a place each seen
    # with other partners in the same template
    split: dict[bool, list[str]] = {True: [], False: []}
    for t in templates:
        for i, c in enumerate(colours):
            for j, p in enumerate(places):
                split[(i + j) % 2 == 0].append(t.format(c=c, p=p))
    saved_memo, saved_cache = extract._memo, dict(extract._cached)
    extract._memo = extract._TagMemo()
    try:
        extract._cached.clear()
        learnt = extract.extract_captions(split[True])  # spaCy tags these; the memo learns
        nlp = extract._tagger()
        fresh = split[False]
        settled = [c for c in fresh if extract._memo.tags(nlp.tokenizer(c)) is not None]
        assert len(settled) >= len(fresh) // 2
        assert extract._memo.seen["above"][0] == ""  # IN in one template, RB in another
        via_memo = extract.extract_captions(fresh)
        extract._memo = extract._TagMemo()  # no memo: spaCy on every caption
        extract._cached.clear()
        assert extract.extract_captions(fresh) == via_memo
        assert learnt and all(learnt)
    finally:
        extract._memo = saved_memo
        extract._cached.clear()
        extract._cached.update(saved_cache)
