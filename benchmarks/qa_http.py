"""Open-world ``/ask`` accuracy as a user gets it: HTTP ingestion, the persisted object index.

For each (preset, seed): a fresh running stack (``uvicorn api.main:app`` + a Milvus Lite server
+ SQLite, ``demo.launch.LocalStack``, no auth, no rate limit); the scenario's UAVs registered with
their camera profiles (``POST /uavs``); every frame uploaded in time-ordered batches
(``POST /uavs/{id}/frames/batch``: caption, pose, detector boxes, which the server projects;
360° cameras send ground positions, as the simulated fleet does), so the object index is built
by the upload itself; then every question of :mod:`simulator.questions_open` through
``POST /ask`` (extractive backend, no language model), judged by
``services.qa.scoring.judge_open``. Ground truth is used by the judge alone.

Seeds (fixed before measuring; none of them overlaps the in-process splits' report / confirm
seeds of ``benchmarks/qa_open.py`` or the pre-registered block 7000–7099):

- ``calibration`` 10–17 (10–11 until 22 Dec 2026 16:18 UTC; 12–17 added, never used by any
  other split, for issue 17's per-family maps, ~80 answers per family): ``--calibrate`` asks
  with ``min_confidence`` 1.0, so every answer comes back in ``best_guess`` with its raw
  score, and refits the isotonic map and the ``unknown`` threshold (rule: the lowest
  threshold whose confidently-wrong rate on these seeds is ≤ 4 %, a margin under the 5 %
  target; ``qa_open.calibrate``) into ``services/qa/calibration.json``.
- ``fresh50`` 50–52 and ``fresh60`` 60–62: evaluation blocks, each measured once with the
  shipped default threshold.
- ``fresh70`` 70–72 (committed 2026-12-22, session 11, before any run on it): the block for
  the index-fusion / support / confidence changes of that session, measured once after the
  calibration refit; 60–62 is re-measured beside it for comparison only.
- ``fresh80`` 80–82 (committed 2026-12-22, before any run on it): the block for the count
  kind / confidence changes of issue 17's count work, measured once after the calibration refit.
- ``fresh90`` 90–92 (committed 2026-12-22, before any run on it): the block for the calibration
  split's extension to 10–17 (fit and threshold rule unchanged), measured once after the refit.
- ``dev`` 0–2: what those changes were developed on (``--seeds`` picks a subset).

    nice -n 10 python -m benchmarks.qa_http --split calibration --calibrate
    nice -n 10 python -m benchmarks.qa_http --split fresh50
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")

import httpx  # noqa: E402

from benchmarks.qa_open import FRAMES_PER_UAV, PRESETS, calibrate, markdown, summarise  # noqa: E402

SPLITS = {
    "dev": [0, 1, 2], "calibration": list(range(10, 18)), "fresh50": [50, 51, 52],
    "fresh60": [60, 61, 62], "fresh70": [70, 71, 72], "fresh80": [80, 81, 82],
    "fresh90": [90, 91, 92],
}  # fmt: skip
BATCH = 100
PORT_BASE = 18100  # this session's port range (181xx); --port-base for a second run beside it


def _frame_body(frame: Any, cam: Any) -> dict[str, Any]:
    """One scenario frame as a batch-upload item: boxes for a nadir camera, ground positions
    for a 360° camera (projected on board)."""
    from simulator.fleet import onboard_positions

    if cam.panoramic:
        frame = onboard_positions(frame, cam)
        dets = [{"label": d["label"], "position": list(d["position"])} for d in frame.detections]
    else:
        dets = [{"label": d.label, "box": list(d.bbox)} for d in frame.detections or ()]
    return {
        "index": frame.index, "time": frame.time, "pose": list(frame.pose),
        "caption": frame.caption or None, "payload_bits": frame.payload_bits,
        "detections": dets[:100] or None,
    }  # fmt: skip


def ingest(client: httpx.Client, scenario: Any) -> dict[str, float]:
    """Register the UAVs and upload every captioned frame, UAVs side by side in time order."""
    for u in scenario.uavs:
        cam = {k: getattr(u.camera, k) for k in ("width", "height", "fov_deg", "pitch_deg")}
        cam["projection"] = u.camera.projection
        body = {"id": u.id, "platform": u.platform, "camera_profile": cam}
        client.post("/uavs", json=body).raise_for_status()
    batches = []
    for u in scenario.uavs:
        rows = [f for f in scenario.frames_of(u.id) if f.caption]
        batches += [(u, rows[i : i + BATCH]) for i in range(0, len(rows), BATCH)]
    batches.sort(key=lambda b: b[1][0].time)
    t0, frames = time.perf_counter(), 0
    for u, rows in batches:
        items = [_frame_body(f, u.camera) for f in rows]
        r = client.post(f"/uavs/{u.id}/frames/batch", json={"round_id": 0, "frames": items})
        if r.status_code >= 300:
            raise RuntimeError(f"upload {u.id}: {r.status_code} {r.text[:400]}")
        frames += len(items)
    return {"frames": frames, "ingest_s": round(time.perf_counter() - t0, 1)}


def ask_all(
    client: httpx.Client, questions: list[Any], *, preset: str, seed: int, calibrating: bool
) -> list[dict[str, Any]]:
    """Every question through ``POST /ask``, judged (and, calibrating, the withheld guess)."""
    from services.qa.scoring import judge_open

    rows = []
    for q in questions:
        body: dict[str, Any] = {"question": q.question}
        if calibrating:
            body["min_confidence"] = 1.0  # every answer withheld: raw score + answer in best_guess
        t0 = time.perf_counter()
        r = client.post("/ask", json=body)
        ms = (time.perf_counter() - t0) * 1000
        if r.status_code != 200:
            raise RuntimeError(f"/ask {q.question!r}: {r.status_code} {r.text[:400]}")
        pred = r.json()
        guess = pred.get("best_guess") or {}
        ok = judge_open(q.family, q.expected, pred)
        would = judge_open(q.family, q.expected, {**pred, **guess}) if guess else ok
        rows.append({
            "preset": preset, "seed": seed, "family": q.family, "style": q.style,
            "question": q.question, "type": pred["type"], "answer": pred["answer"],
            "correct": bool(ok), "would_be_correct": bool(would), "withheld": bool(guess),
            "confidence": pred.get("confidence"), "raw": guess.get("raw", pred.get("confidence")),
            "ms": round(ms, 2), "expected": q.expected,
        })  # fmt: skip
        if q.family == "count":  # what was counted, to read a count's errors afterwards
            rows[-1]["objects"] = [
                {
                    k: o.get(k)
                    for k in ("id", "label", "labels", "observations", "similarity", "attributes")
                }
                for o in pred.get("objects") or []
            ]
    return rows


def _instances(database_url: str) -> int:
    """How many object instances the upload fused (read from the stack's database)."""
    from sqlalchemy import create_engine, func, select

    from services.objects.models import ObjectInstance

    engine = create_engine(database_url)
    try:
        with engine.connect() as c:
            return int(c.scalar(select(func.count()).select_from(ObjectInstance)) or 0)
    finally:
        engine.dispose()


def run_seed(
    preset: str, seed: int, *, slot: int, per_family: int, calibrating: bool, say: Any
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """One scenario on its own fresh stack: ingest over HTTP, then ask over HTTP."""
    from demo.launch import LocalStack, demo_settings
    from simulator.generate import generate_scenario
    from simulator.questions_open import make_open_questions

    scenario = generate_scenario(
        preset, seed=seed, frames_per_uav=FRAMES_PER_UAV[preset], detections=True
    )
    questions = make_open_questions(scenario, seed=seed, per_family=per_family)
    tmp = Path(tempfile.mkdtemp(prefix="laqa-qa-http-"))
    port = slot
    settings = demo_settings(
        tmp / "data", port=port, milvus_port=port + 1, auth_enabled=False,
        milvus_collection_prefix="qh" + uuid.uuid4().hex[:8],
    )  # fmt: skip
    stack = LocalStack(settings, log_dir=tmp / "logs", worker=False).start(timeout_s=300)
    try:
        with httpx.Client(base_url=stack.url, timeout=600) as client:
            client.get("/readyz", timeout=300).raise_for_status()
            info = ingest(client, scenario)
            say(f"{preset} seed {seed}: {info['frames']} frames in {info['ingest_s']} s")
            info["instances"] = _instances(settings.database_url)
            rows = ask_all(client, questions, preset=preset, seed=seed, calibrating=calibrating)
        return rows, info
    finally:
        stack.stop()
        if os.environ.get("LAQA_QA_HTTP_KEEP"):  # development: keep the stack's data to inspect
            say(f"kept {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)


def at_threshold(rows: list[dict[str, Any]], table: dict[str, Any]) -> list[dict[str, Any]]:
    """Rows of a calibrating run (every answer withheld) as the refitted map and threshold
    would have answered them: a withheld answer at or above the threshold (and above 0.0,
    as ``confidence.finalise`` has it) is given."""
    from benchmarks.qa_open import calibrated_rows

    out = []
    for r, cal in zip(rows, calibrated_rows(rows, table).tolist(), strict=True):
        if r["type"] != "unknown":  # calibrated 1.0: answered even at min_confidence 1.0
            out.append(r)
        elif r["withheld"] and cal >= table["unknown_below"] and cal > 0.0:
            out.append({**r, "type": "answered", "correct": r["would_be_correct"]})
        else:
            out.append({**r, "type": "unknown"})
    return out


def run(
    *, split: str, presets: list[str] | None = None, per_family: int = 5,
    out: Path | None = None, calibrate_to: Path | None = None, say: Any = print,
    port_base: int = PORT_BASE, withheld: bool = False, seeds: list[int] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """One split over HTTP; returns the summary (JSON / Markdown under ``out``)."""
    os.environ["LAQA_RATE_LIMIT_PER_MINUTE"] = "0"  # measure answers, not the limiter
    presets = list(presets or PRESETS)
    if seeds is not None and not set(seeds) <= set(SPLITS[split]):
        raise ValueError(f"--seeds {seeds} are not all in split {split!r} {SPLITS[split]}")
    seeds = list(seeds) if seeds is not None else SPLITS[split]
    rows: list[dict[str, Any]] = []
    scenarios = []
    slot = 0
    for preset in presets:
        for seed in seeds:
            r, info = run_seed(
                preset, seed, slot=port_base + 2 * slot, per_family=per_family,
                calibrating=withheld or calibrate_to is not None, say=say,
            )  # fmt: skip
            slot += 1
            rows += r
            scenarios.append({"preset": preset, "seed": seed, **info})
    summary = summarise(rows)
    result: dict[str, Any] = {
        "split": split, "seeds": seeds, "presets": presets, "path": "http+object-index",
        "scenarios": scenarios, "load_avg": [round(v, 2) for v in os.getloadavg()], **summary,
    }  # fmt: skip
    md = markdown(summary, split, seeds, presets).replace("(extractive", "(HTTP, object index")
    if calibrate_to is not None:
        result["calibration"] = table = calibrate(rows, calibrate_to)
        rows = at_threshold(rows, table)
        result["at_threshold"] = summarise(rows)
        md = markdown(result["at_threshold"], split, seeds, presets).replace(
            "(extractive", f"(HTTP, object index; refitted threshold {table['unknown_below']}"
        )
    result["markdown"] = md
    _write(out, split, result, rows)
    return result


def rescore(path: Path, table: dict[str, Any], out: Path | None = None) -> dict[str, Any]:
    """A ``--withheld`` run's rows as the service answers them with ``table`` (its map and
    threshold, applied exactly as ``confidence.finalise`` does)."""
    data = json.loads(path.read_text())
    rows = at_threshold(data["rows"], table)
    summary = summarise(rows)
    md = (
        markdown(summary, data["split"], data["seeds"], data["presets"])
        .replace("(extractive", f"(HTTP, object index, threshold {table['unknown_below']}")
        .replace("(in process, small memory)", "(over HTTP, client side, small memory)")
    )
    result = {**{k: data[k] for k in ("split", "seeds", "presets", "path", "scenarios")},
              "load_avg": data.get("load_avg"), "threshold": table["unknown_below"],
              "fitted_on": table.get("fitted_on"), **summary, "markdown": md}  # fmt: skip
    _write(out, data["split"], result, rows)
    return result


def refit(path: Path, calibrate_to: Path, out: Path | None = None) -> dict[str, Any]:
    """Refit the calibration from a ``--calibrate`` run's saved rows (no new ingestion): the
    rows' raw scores and judgements, the withheld answers restored to ``unknown`` first."""
    data = json.loads(path.read_text())
    rows = [{**r, "type": "unknown"} if r.get("withheld") else r for r in data["rows"]]
    table = calibrate(rows, calibrate_to)
    rows = at_threshold(rows, table)
    summary = summarise(rows)
    md = markdown(summary, data["split"], data["seeds"], data["presets"]).replace(
        "(extractive", f"(HTTP, object index; refitted threshold {table['unknown_below']}"
    )
    result = {**{k: data[k] for k in ("split", "seeds", "presets", "path", "scenarios")},
              "load_avg": data.get("load_avg"), "calibration": table, "at_threshold": summary,
              "markdown": md}  # fmt: skip
    _write(out, data["split"], result, rows)
    return result


def _write(out: Path | None, split: str, result: dict[str, Any], rows: list[Any]) -> None:
    """``qa_http_<split>.json`` (the result and its rows) and ``.md`` under ``out``, if given."""
    if out is None:
        return
    out.mkdir(parents=True, exist_ok=True)
    (out / f"qa_http_{split}.json").write_text(
        json.dumps({**result, "rows": rows}, indent=1, default=str)
    )
    (out / f"qa_http_{split}.md").write_text(result["markdown"] + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--split", choices=sorted(SPLITS), required=True)
    ap.add_argument("--presets", nargs="+", default=list(PRESETS))
    ap.add_argument("--per-family", type=int, default=5)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    ap.add_argument("--calibrate", action="store_true", help="refit confidence on this split")
    ap.add_argument(
        "--withheld",
        action="store_true",
        help="ask as --calibrate does (every answer withheld with its raw score) "
        "and apply the shipped calibration table to the rows afterwards",
    )
    ap.add_argument("--port-base", type=int, default=PORT_BASE)
    ap.add_argument("--seeds", type=int, nargs="+", default=None, help="a subset of the split")
    ap.add_argument(
        "--rescore",
        type=Path,
        default=None,
        help="a --withheld run's JSON: score it with services/qa/calibration.json",
    )
    ap.add_argument(
        "--refit",
        type=Path,
        default=None,
        help="a --calibrate run's JSON: refit services/qa/calibration.json from its rows",
    )
    args = ap.parse_args()
    if args.calibrate and args.split != "calibration":
        ap.error("--calibrate fits on the calibration split only")
    from services.qa.confidence import CALIBRATION_FILE

    if args.refit is not None:
        result = refit(args.refit, CALIBRATION_FILE, args.out)
        print(result["markdown"], "\nunknown_below:", result["calibration"]["unknown_below"])
        return
    if args.rescore is not None:
        result = rescore(args.rescore, json.loads(CALIBRATION_FILE.read_text()), args.out)
        print(result["markdown"])
        return
    result = run(
        split=args.split, presets=args.presets, per_family=args.per_family, out=args.out,
        calibrate_to=CALIBRATION_FILE if args.calibrate else None, port_base=args.port_base,
        withheld=args.withheld, seeds=args.seeds,
    )  # fmt: skip
    print(result["markdown"])
    if "calibration" in result:
        print("unknown_below:", result["calibration"]["unknown_below"])


if __name__ == "__main__":
    main()
