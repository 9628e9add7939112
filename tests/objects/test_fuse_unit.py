"""The fusion step on constructed mentions (no database, no embedder): which mentions join
which track."""

from __future__ import annotations

import numpy as np

from services.objects.fuse import FusedMention, Fuser, new_track


def _unit(*xs: float) -> np.ndarray:
    v = np.array(xs, dtype=np.float32)
    return v / np.linalg.norm(v)


# taxi and sedan are far apart as words (cosine 0.4, under every same-kind threshold)
TAXI = _unit(1.0, 0.0, 0.0)
SEDAN = _unit(0.4, float(np.sqrt(1 - 0.4**2)), 0.0)
VECS = {"taxi": TAXI, "sedan": SEDAN}


def _taxi_track() -> Fuser:
    track = new_track(FusedMention("taxi", TAXI, 63.0, -2.0, 0.0, 3.0))
    return Fuser([track], VECS)


def test_caption_word_with_the_detectors_word_joins_the_track_of_that_word() -> None:
    # a frame whose caption says "sedan" where the detector boxed the taxi: one object
    fuser = _taxi_track()
    m = FusedMention("sedan", SEDAN, 63.5, -2.2, 0.0, 3.0, alias=("taxi", TAXI))
    assert fuser.assign_frame([m]) == [0]
    assert len(fuser.tracks) == 1 and fuser.tracks[0].labels == {"taxi": 1, "sedan": 1}


def test_caption_word_alone_of_another_kind_starts_its_own_track() -> None:
    fuser = _taxi_track()
    m = FusedMention("sedan", SEDAN, 63.5, -2.2, 0.0, 3.0)
    assert fuser.assign_frame([m]) == [1]
    assert len(fuser.tracks) == 2


def test_detectors_word_does_not_reach_past_the_gate() -> None:
    fuser = _taxi_track()
    far = FusedMention("sedan", SEDAN, 120.0, -2.0, 0.0, 3.0, alias=("taxi", TAXI))
    assert fuser.assign_frame([far]) == [1]


def _at_cos(c: float) -> np.ndarray:
    return _unit(c, 0.0, float(np.sqrt(1 - c**2)))


def test_a_generic_word_detected_on_the_same_spot_joins_but_not_a_person() -> None:
    car, person = _at_cos(0.52), _at_cos(0.40)  # taxi / car, taxi / person as MiniLM has them
    fuser = Fuser([new_track(FusedMention("taxi", TAXI, 0.0, 0.0, 0.0, 3.0))],
                  {**VECS, "car": car, "person": person})  # fmt: skip
    assert fuser.assign_frame([FusedMention("car", car, 1.0, 1.0, 0.0, 3.0)]) == [0]
    assert fuser.assign_frame([FusedMention("person", person, 1.0, 0.0, 0.0, 3.0)]) == [1]
    # beyond a detection's own uncertainty the words must agree as the gate asks
    other = Fuser([new_track(FusedMention("taxi", TAXI, 0.0, 0.0, 0.0, 3.0))], {"car": car})
    assert other.assign_frame([FusedMention("car", car, 6.0, 0.0, 0.0, 3.0)]) == [1]
