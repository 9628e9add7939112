"""A detector's label keeps its modifiers ("injured person") while captions and queries drop
them ("person"): search must still take the label for the query's kind, and only when the
extra words are modifiers, not a compound noun naming another kind ("police car")."""

from __future__ import annotations

from typing import Any

from services.objects import service
from services.objects.extract import kind_phrase
from tests.objects.conftest import Env

CAMERA_UP = 40.0


def test_kind_phrase_drops_modifiers_and_keeps_compound_nouns() -> None:
    assert kind_phrase("injured person") == "person"
    assert kind_phrase("overturned trucks") == "truck"
    assert kind_phrase("electric scooter") == "scooter"
    assert kind_phrase("police car") == "police car"
    assert kind_phrase("fire truck") == "fire truck"
    assert kind_phrase("person") == "person"


def _labels(env: Env, s: Any, text: str) -> set[str]:
    hits = service.search_objects(s, store=env.store, embedder=env.embedder, text=text)
    return {h.object.label for h in hits}


def test_person_finds_the_injured_person_a_detector_named(env: Env) -> None:
    rows = [
        ("uav-01", 0, 10.0 + k, (100.0, 200.0, CAMERA_UP), "A road beside a building.")
        for k in range(3)
    ] + [("uav-01", 0, 20.0 + k, (-300.0, 50.0, CAMERA_UP), "A street corner.") for k in range(3)]
    dets = {k: [{"label": "injured person", "position": [101.0, 201.0, 0.0]}] for k in range(3)}
    dets.update({k: [{"label": "police car", "position": [-299.0, 51.0, 0.0]}] for k in (3, 4, 5)})
    env.upload(rows, detections=dets)
    with env.session() as s:
        labels = _labels(env, s, "person")  # what /ask searches for "people"
        assert "injured person" in labels, labels
        assert "police car" not in _labels(env, s, "person")
        # a compound noun is its own kind: "cars" does not take the police car at 1.0
        hits = service.search_objects(s, store=env.store, embedder=env.embedder, text="cars")
        assert all(h.similarity < 1.0 for h in hits if h.object.label == "police car")
