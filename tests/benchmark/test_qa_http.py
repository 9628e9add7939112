"""The calibration rule of the open-world benchmarks and the HTTP harness's upload bodies."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np

from benchmarks.qa_http import SPLITS, _frame_body
from benchmarks.qa_open import SPLITS as IN_PROCESS
from benchmarks.qa_open import TARGET_CONFIDENTLY_WRONG, calibrate


def _rows(seed: int = 0, n: int = 400) -> list[dict]:
    rng = np.random.default_rng(seed)
    raw = rng.uniform(0, 1, n)
    ok = rng.uniform(0, 1, n) < raw  # P(right) = raw: a well-ordered score
    return [{"preset": "p", "seed": 1, "raw": float(r), "would_be_correct": bool(o)}
            for r, o in zip(raw, ok, strict=True)]  # fmt: skip


def test_threshold_is_the_lowest_keeping_confidently_wrong_under_target(tmp_path) -> None:
    rows = _rows()
    table = calibrate(rows, tmp_path / "cal.json")
    assert (
        json.loads((tmp_path / "cal.json").read_text())["unknown_below"] == table["unknown_below"]
    )
    cal = np.interp([r["raw"] for r in rows], table["raw"], table["calibrated"])
    ok = np.array([r["would_be_correct"] for r in rows])

    def wrong_rate(t: float) -> float:
        return float(np.mean((cal >= t) & ~ok))

    t = table["unknown_below"]
    assert 0.0 < t < 1.0
    assert wrong_rate(t) <= TARGET_CONFIDENTLY_WRONG
    lower = [c for c in np.unique(np.round(cal, 4)) if c < t]
    assert lower and wrong_rate(max(lower)) > TARGET_CONFIDENTLY_WRONG  # none lower would do


def test_http_seed_blocks_are_disjoint_from_calibration_and_prereg() -> None:
    cal = set(SPLITS["calibration"])
    for name in ("fresh50", "fresh60", "fresh70", "fresh80", "fresh90"):
        block = set(SPLITS[name])
        assert not block & cal
        assert not block & (set(IN_PROCESS["report"]) | set(IN_PROCESS["confirm"]))
        assert all(not 7000 <= s < 7100 for s in block)


def test_calibration_split_and_fresh90_use_no_other_blocks_seeds() -> None:
    cal = set(SPLITS["calibration"])
    assert cal == set(range(10, 18)) and not cal & set(SPLITS["dev"])
    assert not cal & (set(IN_PROCESS["report"]) | set(IN_PROCESS["confirm"]))
    others = set().union(*(set(v) for k, v in SPLITS.items() if k != "fresh90"))
    assert not set(SPLITS["fresh90"]) & others


def test_nadir_boxes_travel_as_boxes() -> None:
    frame = SimpleNamespace(
        index=3, time=1.5, pose=(1, 2, 50, 0, 0, 0), caption="a red car", payload_bits=8.0,
        detections=[SimpleNamespace(label="car", bbox=(10, 20, 30, 40))],
    )  # fmt: skip
    body = _frame_body(frame, SimpleNamespace(panoramic=False))
    assert body["detections"] == [{"label": "car", "box": [10, 20, 30, 40]}]
    assert body["pose"] == [1, 2, 50, 0, 0, 0] and body["caption"] == "a red car"


def test_a_refit_with_no_feasible_threshold_is_not_written(tmp_path) -> None:
    """One score for all, 20 % of it wrong: only "answer nothing" meets the target."""
    rows = [{**r, "raw": 0.9, "would_be_correct": i % 5 != 0} for i, r in enumerate(_rows())]
    table = calibrate(rows, tmp_path / "cal.json")
    assert not table["feasible"] and table["unknown_below"] > 1.0
    assert not (tmp_path / "cal.json").exists()


def test_each_parsed_family_gets_its_own_map(tmp_path) -> None:
    """Presence tops out near 0.8 and is right; which scores 1.0 and is right half the time:
    one pooled map would rank them the other way round."""
    from benchmarks.qa_open import MIN_FAMILY_ROWS, answer_family
    from services.qa.confidence import apply_table

    rows = [{"preset": "p", "seed": 1, "question": "Did you see a red car?", "raw": 0.8,
             "would_be_correct": True} for _ in range(MIN_FAMILY_ROWS)]  # fmt: skip
    rows += [{"preset": "p", "seed": 1, "question": "Which drones saw the red car?", "raw": 1.0,
              "would_be_correct": i % 2 == 0} for i in range(MIN_FAMILY_ROWS)]  # fmt: skip
    table = calibrate(rows, tmp_path / "cal.json")
    yes_no, which = answer_family(rows[0]["question"]), answer_family(rows[-1]["question"])
    assert set(table["families"]) == {yes_no, which}
    assert apply_table(table, 0.8, yes_no) == 1.0
    assert apply_table(table, 1.0, which) == round(8 / 15, 4)  # 8 of the 15 right
    assert table["unknown_below"] == 1.0  # only the presence answers pass
    assert apply_table(table, 0.8, "count") < 1.0  # a family without a map: the pooled one
    # below what the family's map saw (an empty memory's "no"): the pooled map
    assert apply_table(table, 0.3, yes_no) == apply_table(table, 0.3, None) < 1.0
