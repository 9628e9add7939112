"""Scale-out on one machine: 2 API processes + 3 Celery workers on PostgreSQL + Redis (loopback).

Starts a Milvus Lite server, ``--apis`` processes of ``uvicorn api.main:app`` and ``--workers``
Celery workers (solo pool, one queue), all on one fresh PostgreSQL database and one Redis
(broker, results and the rate-limit counters, under a key prefix of this run). Then drives them,
alternating between the APIs request by request:

- frames: ``--uavs`` UAVs × ``--frames`` frames in JSON batches of ``--batch``, one client thread
  per UAV; a refused batch (429 / 503 / transport error) is sent again with the same
  ``Idempotency-Key``;
- exams: ``--exams`` GAE exams (pilot frames posted first), followed on ``/jobs`` to the end;
- a round: a simulated 3-UAV scenario round (exam on the workers, MemCen, uploads, merge) to
  ``closed`` (``--no-round`` skips it);
- the shared rate limit: one ``robot`` key (``--burst`` requests per window) alternating
  between the APIs gets ``--burst`` answers, not twice as many.

Then it counts, in SQL and in Milvus, against what was sent: every acknowledged frame once in
``frames`` (``stored``) and once in the global collection, no frame twice; every exam once in
``exams`` and finished, on one or more workers; the round once, ``closed``, each of its states
entered once. Prints one JSON report (``--json``) or a short table; exits 1 when a check fails.

    python -m benchmarks.scale_out --pg postgresql+psycopg://postgres@127.0.0.1:5432/test \\
        --redis redis://127.0.0.1:6379/7 --uavs 4 --frames 40 --exams 6
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import httpx  # noqa: E402
import sqlalchemy as sa  # noqa: E402

from services.db.admin import create_database, drop_database  # noqa: E402
from services.memory.server import MilvusLiteServer, free_port  # noqa: E402
from services.stack import wait_http  # noqa: E402

RETRY = {429, 503}
GIVE_UP_S = 180.0


@dataclass
class Cluster:
    """The processes of one run and how to reach them."""

    root: Path
    db_url: str
    env: dict[str, str]
    urls: list[str]
    keys: dict[str, str]
    milvus: MilvusLiteServer
    procs: list[tuple[str, subprocess.Popen[bytes]]] = field(default_factory=list)

    def stop(self) -> None:
        for _, proc in reversed(self.procs):
            with contextlib.suppress(ProcessLookupError):
                proc.terminate()
        for _, proc in reversed(self.procs):
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        self.milvus.stop()


def start_cluster(
    db_url: str, redis_url: str, root: Path, *, apis: int = 2, workers: int = 3, burst: int = 5
) -> Cluster:
    """Migrate, issue the run's keys, start Milvus, the APIs and the workers; wait for the APIs."""
    from services.auth import keys
    from services.db.migrate import upgrade
    from services.db.session import make_engine, session_scope

    upgrade(db_url)
    engine = make_engine(db_url)
    with session_scope(engine) as s:
        issued = {role: keys.create_key(s, role=role, name=f"scale-{role}").key
                  for role in ("admin", "fleet", "robot")}  # fmt: skip
    engine.dispose()
    data = root / "data"
    milvus = MilvusLiteServer(data_dir=root / "milvus", port=free_port()).start()
    ports = [free_port() for _ in range(apis)]
    urls = [f"http://127.0.0.1:{p}" for p in ports]
    run = uuid.uuid4().hex[:8]
    env = {k: v for k, v in os.environ.items() if not k.startswith("LAQA_")} | {
        "LAQA_DATA_DIR": str(data),
        "LAQA_BLOB_ROOT": str(data / "blobs"),
        "LAQA_DATABASE_URL": db_url,
        "LAQA_MILVUS_URI": milvus.uri,
        "LAQA_MILVUS_COLLECTION_PREFIX": f"scale{run}",
        "LAQA_BROKER_URL": redis_url,
        "LAQA_RESULT_BACKEND": redis_url,
        "LAQA_BROKER_KEY_PREFIX": f"scale-{run}-",
        "LAQA_GAE_QUEUE": f"scale-{run}",
        "LAQA_AUTH_ENABLED": "true",
        "LAQA_API_KEY": issued["fleet"],  # the orchestrator's calls to the other services
        "LAQA_RATE_LIMIT_PER_MINUTE": str(6 * burst),
        "LAQA_RATE_LIMIT_BURST": str(burst),  # `burst` requests in any 10 s for a robot key
        "LAQA_RATE_LIMIT_ROLE_PER_MINUTE": json.dumps({"admin": 0, "fleet": 0}),
        # the round's service calls are spread over both APIs too
        "LAQA_INGESTION_URL": urls[0],
        "LAQA_ALLOCATION_URL": urls[0],
        "LAQA_GAE_URL": urls[-1],
        "LAQA_QA_URL": urls[-1],
        "LAQA_ORCHESTRATOR_URL": urls[0],
        "LAQA_LOG_FORMAT": "json",
        "PYTHONPATH": str(REPO),
        "PYTHONUNBUFFERED": "1",
    }
    cluster = Cluster(root, db_url, env, urls, issued, milvus)
    logs = root / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    try:
        for i, port in enumerate(ports):
            cmd = [sys.executable, "-m", "uvicorn", "api.main:app", "--host", "127.0.0.1"]
            cmd += ["--port", str(port), "--log-level", "warning"]
            cluster.procs.append((f"api-{i}", _spawn(cmd, env | {"LAQA_PORT": str(port)},
                                                     logs / f"api-{i}.log")))  # fmt: skip
        for i in range(workers):
            cmd = [sys.executable, "-m", "celery", "-A", "workers.celery_app:celery_app"]
            cmd += ["worker", "--pool", "solo", "-Q", env["LAQA_GAE_QUEUE"], "-n", f"w{i}@%h"]
            cmd += ["--loglevel", "WARNING", "--without-gossip", "--without-mingle"]
            cluster.procs.append((f"worker-{i}", _spawn(cmd, env, logs / f"worker-{i}.log")))
        for (_, proc), url in zip(cluster.procs, urls, strict=False):
            wait_http(f"{url}/healthz", timeout_s=300, process=proc)
    except BaseException:
        cluster.stop()
        raise
    return cluster


def _spawn(cmd: list[str], env: dict[str, str], log: Path) -> subprocess.Popen[bytes]:
    out = open(log, "ab")  # noqa: SIM115 - the child owns it
    return subprocess.Popen(  # noqa: S603
        cmd, env=env, cwd=REPO, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
    )


def _send(
    cluster: Cluster, i: int, method: str, path: str, *, key: str = "admin", **kw: Any
) -> httpx.Response:
    """One request to API ``i % n``, again with the same Idempotency-Key (on the next API)
    while it is refused for load (429 / 503) or the connection fails."""
    headers = {"X-API-Key": cluster.keys[key], "Idempotency-Key": uuid.uuid4().hex}
    deadline = time.monotonic() + GIVE_UP_S
    while True:
        url = cluster.urls[i % len(cluster.urls)]
        try:
            r = httpx.request(method, url + path, headers=headers, timeout=120, **kw)
            if r.status_code not in RETRY and not (
                r.status_code == 409 and "in progress" in r.text
            ):
                return r
        except httpx.TransportError:
            pass
        if time.monotonic() > deadline:
            raise RuntimeError(f"{method} {path} not accepted in {GIVE_UP_S} s")
        i += 1
        time.sleep(0.2)


def _ok(r: httpx.Response, *codes: int) -> dict[str, Any]:
    if r.status_code not in (codes or (200, 201, 202)):
        raise RuntimeError(f"{r.request.method} {r.request.url}: {r.status_code} {r.text[:300]}")
    return r.json()


def drive_frames(cluster: Cluster, *, uavs: int, frames: int, batch: int) -> dict[str, Any]:
    """Each UAV's frames in batches, one thread per UAV, the batches alternating APIs."""
    ids = [f"scale-{uuid.uuid4().hex[:6]}-{u}" for u in range(uavs)]
    for n, uav in enumerate(ids):
        _ok(_send(cluster, n, "POST", "/uavs", json={"id": uav}), 201)
    acked: dict[str, list[int]] = {u: [] for u in ids}
    errors: list[str] = []

    def run(n: int, uav: str) -> None:
        try:
            for start in range(0, frames, batch):
                body = {"frames": [
                    {"index": k, "time": float(k), "pose": [10.0 * k, 5.0 * n, 40.0, 0, 0, 0],
                     "caption": f"{uav} frame {k}: a parked car by a warehouse"}
                    for k in range(start, min(start + batch, frames))
                ]}  # fmt: skip
                r = _send(
                    cluster, n + start // batch, "POST", f"/uavs/{uav}/frames/batch", json=body
                )
                acked[uav] += [f["id"] for f in _ok(r, 201)["frames"]]
        except Exception as exc:  # noqa: BLE001 - reported as a failed check
            errors.append(f"{uav}: {exc}")

    t0 = time.monotonic()
    threads = [threading.Thread(target=run, args=(n, u)) for n, u in enumerate(ids)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    elapsed = time.monotonic() - t0
    sent = uavs * frames
    return {"uavs": ids, "acked": acked, "sent": sent, "errors": errors,
            "seconds": round(elapsed, 2), "frames_per_s": round(sent / elapsed, 2)}  # fmt: skip


def drive_exams(cluster: Cluster, *, exams: int, deadline_s: float = 300) -> dict[str, Any]:
    """``exams`` exams on one round, created on alternating APIs and followed to the end."""
    uav = f"scale-exam-{uuid.uuid4().hex[:6]}"
    _ok(_send(cluster, 0, "POST", "/uavs", json={"id": uav}), 201)
    body = {"uavs": [{"id": uav, "payload_bits": 1e9, "frames_total": 10}],
            "channel": {"gains": [[1e-9]]}, "start": False}  # fmt: skip
    round_id = int(_ok(_send(cluster, 1, "POST", "/rounds", json=body), 202)["id"])
    pilots = {"round_id": round_id, "frames": [
        {"index": k, "time": 100.0 + k, "pose": [3.0 * k, 1.0, 30.0, 0, 0, 0],
         "caption": f"a red fire truck at gate {k}"} for k in range(4)]}  # fmt: skip
    _ok(_send(cluster, 0, "POST", f"/uavs/{uav}/pilots", json=pilots), 201)
    created = []
    for n in range(exams):
        exam = {"round_id": round_id, "uav_ids": [uav], "questions_per_uav": 2, "seed": n}
        created.append(_ok(_send(cluster, n, "POST", "/exams", json=exam), 202))
    t0, states = time.monotonic(), {}
    while time.monotonic() - t0 < deadline_s:
        for n, c in enumerate(created):
            if states.get(c["job_id"]) not in ("succeeded", "failed", "cancelled"):
                job = _ok(_send(cluster, n, "GET", f"/jobs/{c['job_id']}"), 200)
                states[c["job_id"]] = job["state"]
        if all(s in ("succeeded", "failed", "cancelled") for s in states.values()):
            break
        time.sleep(0.5)
    return {"round_id": round_id, "created": created, "job_states": states,
            "seconds": round(time.monotonic() - t0, 2)}  # fmt: skip


def drive_round(cluster: Cluster, *, deadline_s: float = 600) -> dict[str, Any]:
    """A simulated scenario round to ``closed`` (its M0 ingested first, on both APIs)."""
    from demo.pipeline import simulate
    from services.orchestrator.fleet import frame_body
    from simulator.fleet import ScenarioFleet

    scen = simulate(Path(cluster.env["LAQA_DATA_DIR"]) / "scenarios" / "scale", seed=5,
                    uavs=3, frames=12)  # fmt: skip
    fleet = ScenarioFleet(root=scen)
    for n, uav in enumerate(fleet.initial_memory_uavs):
        spec = fleet.uav_spec(uav)  # what POST /uavs takes of it
        body = {k: spec[k] for k in ("id", "platform", "camera_profile")}
        _ok(_send(cluster, n, "POST", "/uavs", json=body))
        body = {"round_id": 0, "frames": [frame_body(f) for f in fleet.frames(uav)]}
        _ok(_send(cluster, n + 1, "POST", f"/uavs/{uav}/frames/batch", json=body))
    create = {"fleet": {"kind": "scenario", "scenario_dir": str(scen), "upload_batch": 6},
              "exam": {"questions_per_uav": 2, "pilots_per_uav": 3},
              "budgets": {"p_sum_w": 0.3, "p_max_w": 0.1}}  # fmt: skip
    round_id = int(_ok(_send(cluster, 1, "POST", "/rounds", json=create), 202)["id"])
    t0, state, n = time.monotonic(), "", 0
    while time.monotonic() - t0 < deadline_s:
        state = _ok(_send(cluster, n, "GET", f"/rounds/{round_id}"), 200)["state"]
        if state in ("closed", "failed"):
            break
        n += 1
        time.sleep(0.5)
    return {"round_id": round_id, "state": state, "seconds": round(time.monotonic() - t0, 2)}


def probe_rate_limit(cluster: Cluster, *, burst: int) -> dict[str, Any]:
    """A robot key alternating between the APIs: ``burst`` answers in the window, not more."""
    codes = []
    for i in range(2 * burst):
        url = cluster.urls[i % len(cluster.urls)]
        r = httpx.get(url + "/coordinate-frames", headers={"X-API-Key": cluster.keys["robot"]},
                      timeout=60)  # fmt: skip
        codes.append(r.status_code)
    return {"codes": codes, "ok": codes.count(200), "limited": codes.count(429)}


def count(cluster: Cluster, frames: dict[str, Any], exams: dict[str, Any] | None,
          rnd: dict[str, Any] | None) -> dict[str, Any]:  # fmt: skip
    """What SQL and Milvus hold, against what was acknowledged."""
    from services.config import Settings
    from services.memory.client import connect
    from services.memory.store import MemoryStore

    engine = sa.create_engine(cluster.db_url)
    out: dict[str, Any] = {}
    with engine.connect() as conn:
        rows = conn.execute(
            sa.text("SELECT id, uav_id, status FROM frames WHERE uav_id LIKE 'scale-%'")
        ).all()
        load = [r for r in rows if r[1] in frames["acked"]]
        out["sql_frames"] = len(load)
        out["sql_not_stored"] = sum(r[2] != "stored" for r in load)
        out["sql_duplicate_frames"] = conn.execute(sa.text(
            "SELECT count(*) FROM (SELECT uav_id, index FROM frames GROUP BY uav_id, index "
            "HAVING count(*) > 1) d")).scalar_one()  # fmt: skip
        if exams is not None:
            ids = [c["exam_id"] for c in exams["created"]]
            got = conn.execute(
                sa.text("SELECT e.id, e.state, j.worker, j.attempts FROM exams e "
                        "LEFT JOIN jobs j ON j.id = e.job_id WHERE e.round_id = :r"),
                {"r": exams["round_id"]},
            ).all()  # fmt: skip
            out["sql_exams"] = len(got)
            out["exam_ids_match"] = sorted(r[0] for r in got) == sorted(ids)
            out["exam_states"] = dict(Counter(r[1] for r in got))
            out["exam_workers"] = dict(Counter((r[2] or "").split("@")[0] for r in got))
        if rnd is not None:
            out["sql_rounds_closed"] = conn.execute(
                sa.text("SELECT count(*) FROM rounds WHERE id = :r AND state = 'closed'"),
                {"r": rnd["round_id"]},
            ).scalar_one()
            entered = conn.execute(
                sa.text("SELECT to_state FROM round_events WHERE round_id = :r"),
                {"r": rnd["round_id"]},
            ).scalars().all()  # fmt: skip
            out["round_states_entered_twice"] = sorted(
                s for s, k in Counter(entered).items() if k > 1
            )
    engine.dispose()
    settings = Settings(milvus_uri=cluster.milvus.uri)
    # read-only: the dimension is not checked by the calls below
    store = MemoryStore(connect(settings), dim=384,
                        prefix=cluster.env["LAQA_MILVUS_COLLECTION_PREFIX"])  # fmt: skip
    acked = [i for ids in frames["acked"].values() for i in ids]
    present = store.existing_ids("global", acked)
    out["acked"] = len(acked)
    out["acked_unique"] = len(set(acked))
    out["milvus_present"] = len(present)
    wanted = set(acked)
    vectors = [r["id"] for page in store.scan("global", output_fields=["id"]) for r in page
               if r["id"] in wanted]  # fmt: skip
    out["milvus_duplicate_vectors"] = len(vectors) - len(set(vectors))
    return out


def verdict(report: dict[str, Any], burst: int) -> list[str]:
    """Every check that failed, in words (empty: all hold)."""
    c, f = report["counts"], report["frames"]
    bad = [f"frame driver: {e}" for e in f["errors"]]
    if not (c["acked"] == c["acked_unique"] == f["sent"] == c["sql_frames"] == c["milvus_present"]):
        bad.append(f"frames: sent {f['sent']}, acked {c['acked']} ({c['acked_unique']} unique), "
                   f"SQL {c['sql_frames']}, Milvus {c['milvus_present']}")  # fmt: skip
    if c["sql_not_stored"] or c["sql_duplicate_frames"] or c["milvus_duplicate_vectors"]:
        bad.append(f"frames not stored / duplicated: {c}")
    if "exams" in report:
        ex = report["exams"]
        if c["sql_exams"] != len(ex["created"]) or not c["exam_ids_match"]:
            bad.append(f"exams: created {len(ex['created'])}, SQL {c['sql_exams']}")
        if set(ex["job_states"].values()) != {"succeeded"}:
            bad.append(f"exam jobs: {ex['job_states']}")
    if "round" in report:
        if report["round"]["state"] != "closed" or c["sql_rounds_closed"] != 1:
            bad.append(f"round: {report['round']}")
        if c["round_states_entered_twice"]:
            bad.append(f"round states entered twice: {c['round_states_entered_twice']}")
    rl = report["rate_limit"]
    if rl["ok"] != burst or rl["limited"] != burst:
        bad.append(f"shared rate limit: {rl['codes']} (want {burst} x 200 then 429)")
    return bad


def _phase(report: dict[str, Any], name: str, drive: Any, wanted: Any) -> dict[str, Any] | None:
    """Run one load phase into ``report[name]``; an exception is a failure, not a crash (the
    counts are still taken)."""
    if not wanted:
        return None
    try:
        report[name] = drive()
    except Exception as exc:  # noqa: BLE001 - reported
        report.setdefault("phase_errors", []).append(f"{name}: {exc}")
        return None
    return report[name]


def run(args: argparse.Namespace) -> dict[str, Any]:
    root = Path(tempfile.mkdtemp(prefix="laqa-scale-"))
    db_url = create_database(args.pg, prefix="laqa_scale_")
    cluster, passed = None, False
    try:
        t0 = time.monotonic()
        cluster = start_cluster(db_url, args.redis, root, apis=args.apis, workers=args.workers,
                                burst=args.burst)  # fmt: skip
        report: dict[str, Any] = {"apis": args.apis, "workers": args.workers,
                                  "start_s": round(time.monotonic() - t0, 1)}  # fmt: skip
        report["rate_limit"] = probe_rate_limit(cluster, burst=args.burst)
        report["frames"] = drive_frames(cluster, uavs=args.uavs, frames=args.frames,
                                        batch=args.batch)  # fmt: skip
        ex = _phase(report, "exams", lambda: drive_exams(cluster, exams=args.exams), args.exams)
        rnd = _phase(report, "round", lambda: drive_round(cluster), args.round)
        report["counts"] = count(cluster, report["frames"], ex, rnd)
        report["frames"].pop("acked")
        report["failures"] = report.pop("phase_errors", []) + verdict(report, args.burst)
        report["loadavg"] = Path("/proc/loadavg").read_text().split()[:3]
        passed = not report["failures"]
        report["logs"] = str(root / "logs") if args.keep or not passed else "(removed: --keep)"
        return report
    finally:
        if cluster is not None:
            cluster.stop()
        drop_database(args.pg, db_url)
        if passed and not args.keep:  # a failed run keeps its logs
            shutil.rmtree(root, ignore_errors=True)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--pg",
        default="postgresql+psycopg://postgres@127.0.0.1:5432/test",
        help="admin URL of the PostgreSQL server (a fresh database is made on it)",
    )
    p.add_argument("--redis", default="redis://127.0.0.1:6379/7")
    p.add_argument("--apis", type=int, default=2)
    p.add_argument("--workers", type=int, default=3)
    p.add_argument("--uavs", type=int, default=4)
    p.add_argument("--frames", type=int, default=40, help="frames per UAV")
    p.add_argument("--batch", type=int, default=10)
    p.add_argument("--exams", type=int, default=6)
    p.add_argument("--round", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--burst", type=int, default=5)
    p.add_argument("--json", action="store_true")
    p.add_argument("--keep", action="store_true", help="keep the run's directory (its logs)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    report = run(args)
    if args.json:
        print(json.dumps(report))
    else:
        for key in ("apis", "workers", "start_s", "frames", "exams", "round", "rate_limit",
                    "counts", "loadavg", "failures"):  # fmt: skip
            if key in report:
                print(f"{key}: {json.dumps(report[key], default=str)}")
    return 1 if report["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())
