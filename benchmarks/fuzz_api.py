"""Longer schemathesis run against real stacks on SQLite and on PostgreSQL (issue 20 item 5).

For each database: an all-in-one stack (``uvicorn api.main:app`` + Milvus Lite, via
``demo.launch.LocalStack``; PostgreSQL on a fresh database of ``--pg-url``), seeded with one
row of every kind, then pass after pass over every operation of its served OpenAPI document,
each pass a new hypothesis seed with ``--examples`` schema-valid and schema-violating cases per
operation, until the database's share of ``--duration`` is spent. Counted: cases sent, 5xx
answers, and schema violations (undocumented status, content type or response body). The
suite's bounded version is ``tests/api_contract/test_fuzz.py`` (SQLite) and
``tests/hardening_faults/test_fuzz_postgres.py``.

Rounds are created with ``start: false`` and ``/ask`` / ``/exams`` stay on the configured
backend, as in the suite: the fuzzer checks what the API accepts and answers, not hundreds of
background round drivers or a local LLM load per request.

With ``--stateful`` the time goes to schemathesis's stateful testing instead: sequences of up
to ``--steps`` calls chained by the OpenAPI links (``api/links.py``: a created UAV uploaded to,
an exam's job polled), batch after batch of ``--examples`` sequences, each call validated the
same way (``benchmarks/stateful_fuzz.py``, which the suite runs bounded).

    python -m benchmarks.fuzz_api --duration 300 [--databases sqlite,postgres] [--json]
    python -m benchmarks.fuzz_api --stateful --duration 300 --steps 10

Exits 1 on any 5xx or schema violation; appends to ``benchmarks/results/fuzz_api.md``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import httpx  # noqa: E402

RESULTS = REPO / "benchmarks" / "results" / "fuzz_api.md"
PROBES = {("GET", "/healthz"), ("GET", "/readyz")}
RAW = (bytes, bytearray, str)  # raw non-JSON bodies: exact tests in the suite cover them
PG_ADMIN_URL = os.environ.get(
    "LAQA_TEST_PG_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)


@dataclass
class Tally:
    """What one database's run saw."""

    cases: int = 0
    server_errors: int = 0
    violations: int = 0
    transport_errors: int = 0
    statuses: Counter[int] = field(default_factory=Counter)
    samples: list[str] = field(default_factory=list)

    def note(self, what: str) -> None:
        if len(self.samples) < 10:
            self.samples.append(what[:500])


def seed(client: httpx.Client) -> dict[str, Any]:
    """One row of every kind through the API; their ids by path parameter name."""
    ids: dict[str, Any] = {"uav_id": "uav-seed", "name": "site-a"}
    client.post("/uavs", json={"id": "uav-seed"}).raise_for_status()
    frame = {"index": 0, "time": 1.0, "pose": [10, 20, 30, 0, 0, 0], "caption": "a red car"}
    r = client.post("/uavs/uav-seed/frames/batch", json={"frames": [frame]})
    ids["frame_id"] = r.json()["frames"][0]["id"]
    ids["ask_id"] = client.post("/ask", json={"question": "Is there a car?"}).json()["id"]
    eye = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    client.post(
        "/coordinate-frames", json={"name": "site-a", "rotation": eye, "translation": [0, 0, 0]}
    )
    body = {
        "uavs": [{"id": "uav-seed", "payload_bits": 1e9}],
        "channel": {"gains": [[1e-9]]},
        "start": False,
    }
    ids["round_id"] = client.post("/rounds", json=body).json()["id"]
    pilot = {**frame, "index": 1, "time": 2.0}
    client.post("/uavs/uav-seed/pilots", json={"round_id": ids["round_id"], "frames": [pilot]})
    r = client.post("/exams", json={"round_id": ids["round_id"], "uav_ids": ["uav-seed"]})
    ids["exam_id"], ids["job_id"] = r.json()["exam_id"], r.json()["job_id"]
    return ids


def _bounded(case: Any) -> Any:
    if case.method == "POST" and isinstance(case.body, dict):
        if case.path == "/rounds":
            case.body["start"] = False
        if case.path in ("/ask", "/exams"):
            case.body.pop("backend", None)
    return case


def _send(case: Any, url: str, tally: Tally, checks: list[Any]) -> None:
    tally.cases += 1
    try:
        response = case.call(base_url=url, timeout=60)
    except Exception as exc:  # noqa: BLE001 - counted, the run goes on
        tally.transport_errors += 1
        tally.note(f"{case.method} {case.path}: transport {type(exc).__name__}: {exc}")
        return
    tally.statuses[response.status_code] += 1
    if response.status_code >= 500:
        tally.server_errors += 1
        tally.note(
            f"{case.method} {case.formatted_path} → {response.status_code}: {response.text[:200]}"
        )
        return
    try:
        case.validate_response(response, checks=checks)
    except Exception as exc:  # noqa: BLE001 - a schema violation, counted
        tally.violations += 1
        tally.note(f"{case.method} {case.formatted_path}: {str(exc)[:300]}")


def fuzz(url: str, ids: dict[str, Any], seconds: float, examples: int) -> tuple[Tally, int]:
    """Passes over every operation until ``seconds`` are spent; the tally and passes done."""
    import schemathesis
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import seed as hyp_seed
    from hypothesis import strategies as st
    from schemathesis import GenerationMode
    from schemathesis.checks import (
        content_type_conformance,
        response_schema_conformance,
        status_code_conformance,
    )

    checks = [status_code_conformance, content_type_conformance, response_schema_conformance]
    schema = schemathesis.openapi.from_url(f"{url}/openapi.json")
    spec = httpx.get(f"{url}/openapi.json", timeout=60).json()
    ops = [
        (m.upper(), p)
        for p, item in spec["paths"].items()
        for m in item
        if m in ("get", "post", "put", "delete", "patch") and (m.upper(), p) not in PROBES
    ]
    tally = Tally()
    deadline = time.monotonic() + seconds
    passes = 0
    while time.monotonic() < deadline:
        for method, path in ops:
            if time.monotonic() >= deadline:
                break
            operation = schema[path][method]
            names = [p.name for p in operation.path_parameters]
            if passes == 0 and names and all(n in ids for n in names) and not len(operation.body):
                _send(
                    operation.Case(path_parameters={n: ids[n] for n in names}), url, tally, checks
                )
            strategies = [operation.as_strategy(GenerationMode.POSITIVE)]
            with contextlib.suppress(Exception):
                strategies.append(operation.as_strategy(GenerationMode.NEGATIVE))
            strategy = st.one_of(strategies).filter(lambda c: not isinstance(c.body, RAW))

            @hyp_seed(passes)
            @settings(
                max_examples=examples,
                deadline=None,
                database=None,
                phases=[Phase.generate],
                suppress_health_check=list(HealthCheck),
            )
            @given(case=strategy.map(_bounded))
            def one(case: Any) -> None:
                _send(case, url, tally, checks)

            one()
        passes += 1
    return tally, passes


def fuzz_stateful(url: str, seconds: float, scenarios: int, steps: int) -> tuple[Tally, int]:
    """Batches of ``scenarios`` link-chained sequences until ``seconds`` are spent; a failing
    check is counted (5xx or violation) and the next batch goes on."""
    from benchmarks.stateful_fuzz import StatefulTally, run_stateful

    tally, seq = Tally(), StatefulTally()
    deadline = time.monotonic() + seconds
    batches = 0
    while time.monotonic() < deadline:
        before = sum(seq.statuses.values())
        errors_before = sum(n for code, n in seq.statuses.items() if code >= 500)
        try:
            run_stateful(url, scenarios=scenarios, steps=steps, derandomize=False, tally=seq)
        except Exception as exc:  # noqa: BLE001 - a failing check, counted; the run goes on
            if sum(n for code, n in seq.statuses.items() if code >= 500) == errors_before:
                tally.violations += 1  # hypothesis stops a batch at its first failure
            tally.note(f"stateful batch {batches}: {str(exc)[:400]}")
        tally.cases += sum(seq.statuses.values()) - before
        batches += 1
    tally.server_errors = sum(n for code, n in seq.statuses.items() if code >= 500)
    tally.statuses = Counter(seq.statuses)
    tally.samples.append(f"linked steps {seq.linked} of {seq.steps}")
    for name, n in seq.transitions.most_common(5):
        tally.samples.append(f"link {name}: {n}")
    return tally, batches


def own_stack(database: str, tmp: Path, pg_url: str) -> tuple[Any, str | None]:
    """A LocalStack on ``database`` (and the URL of the PostgreSQL database to drop afterwards)."""
    from demo.launch import LocalStack, demo_settings

    os.environ["LAQA_RATE_LIMIT_PER_MINUTE"] = "0"
    extra: dict[str, Any] = {"auth_enabled": False}
    created = None
    if database == "postgres":
        from services.db.admin import create_database

        extra["database_url"] = created = create_database(pg_url, prefix="laqa_fuzz_")
    settings = demo_settings(tmp / database / "data", **extra)
    stack = LocalStack(settings, log_dir=tmp / database / "logs", worker=False).start(timeout_s=300)
    return stack, created


def _logged_errors(log: str, limit: int = 5) -> list[str]:
    """The last line of each unhandled error's traceback in the server's JSON log (the tmp
    directory is gone after the run, so the cause is kept with the result)."""
    out = []
    for line in log.splitlines():
        if '"laqa.errors"' not in line:
            continue
        with contextlib.suppress(ValueError):
            exc = json.loads(line).get("exc_info", "")
            out.append("log: " + exc.strip().splitlines()[-1][:300])
    return out[:limit]


def run(args: argparse.Namespace) -> dict[str, Any]:
    out: dict[str, Any] = {
        "when": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "load_before": list(os.getloadavg()),
        "examples_per_operation_and_pass": args.examples,
        "mode": f"stateful, up to {args.steps} steps" if args.stateful else "per operation",
        "databases": {},
    }
    share = args.duration / len(args.databases)
    with tempfile.TemporaryDirectory(prefix="laqa-fuzz-") as tmp:
        for database in args.databases:
            stack, created = own_stack(database, Path(tmp), args.pg_url)
            try:
                with httpx.Client(base_url=stack.url, timeout=300) as client:
                    ids = seed(client)
                started = time.monotonic()
                if args.stateful:
                    tally, passes = fuzz_stateful(stack.url, share, args.examples, args.steps)
                else:
                    tally, passes = fuzz(stack.url, ids, share, args.examples)
                log = (Path(tmp) / database / "logs" / "api.log").read_text(errors="replace")
                tally.samples += _logged_errors(log)
                out["databases"][database] = {
                    "seconds": round(time.monotonic() - started, 1),
                    "passes": passes,
                    "cases": tally.cases,
                    "server_errors": tally.server_errors,
                    "schema_violations": tally.violations,
                    "transport_errors": tally.transport_errors,
                    "tracebacks_in_log": log.count("Traceback"),
                    "statuses": dict(sorted(tally.statuses.items())),
                    "samples": tally.samples,
                }
            finally:
                stack.stop()
                if created:
                    from services.db.admin import drop_database

                    drop_database(args.pg_url, created)
    out["load_after"] = list(os.getloadavg())
    out["ok"] = all(
        d["server_errors"] == 0 and d["schema_violations"] == 0 and d["transport_errors"] == 0
        for d in out["databases"].values()
    )
    return out


def markdown(res: dict[str, Any]) -> str:
    lb, la = res["load_before"], res["load_after"]
    lines = [
        f"## {res['when']}: {res['mode']}, {res['examples_per_operation_and_pass']} "
        + ("sequences per batch" if res["mode"].startswith("stateful") else "cases per pass"),
        "",
        f"Load average (1/5/15 min) before {lb[0]:.1f}/{lb[1]:.1f}/{lb[2]:.1f}, "
        f"after {la[0]:.1f}/{la[1]:.1f}/{la[2]:.1f}.",
        "",
        "| database | seconds | passes | cases | 5xx | schema violations | transport errors |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, d in res["databases"].items():
        lines.append(
            f"| {name} | {d['seconds']:.0f} | {d['passes']} | {d['cases']} | "
            f"{d['server_errors']} | {d['schema_violations']} | {d['transport_errors']} |"
        )
    for name, d in res["databases"].items():
        for s in d["samples"]:
            lines.append(f"- {name}: `{s}`")
    lines += ["", f"Verdict: {'PASS' if res['ok'] else 'FAIL'}.", ""]
    return "\n".join(lines)


def parse(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=300.0, help="seconds, split over databases")
    ap.add_argument("--databases", type=lambda v: v.split(","), default=["sqlite", "postgres"])
    ap.add_argument("--examples", type=int, default=10, help="cases per operation and pass")
    ap.add_argument("--stateful", action="store_true", help="link-chained sequences instead")
    ap.add_argument("--steps", type=int, default=10, help="--stateful: most calls per sequence")
    ap.add_argument("--pg-url", default=PG_ADMIN_URL, help="admin URL; a fresh database is made")
    ap.add_argument("--results", type=Path, default=RESULTS, help="markdown file appended to")
    ap.add_argument("--no-record", action="store_true", help="do not append to --results")
    ap.add_argument("--json", action="store_true", help="print the result as one JSON line")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    res = run(args)
    if not args.no_record:
        args.results.parent.mkdir(parents=True, exist_ok=True)
        new = not args.results.exists()
        with args.results.open("a") as fh:
            if new:
                fh.write("# Fuzzing the API (benchmarks/fuzz_api.py)\n\n")
            fh.write(markdown(res) + "\n")
    print(json.dumps(res) if args.json else markdown(res))
    return 0 if res["ok"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
