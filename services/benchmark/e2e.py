"""End-to-end evaluation in process (``laqa bench``): the paper's Tables III, V, VI, Fig. 8, 10.

Same code paths as the services, without HTTP: frames go through
``services.ingestion.service.ingest_frames`` into a real Milvus Lite server, exams through
``services.gae.service.create_exam`` / ``run_exam``, decisions through
``services.allocation.service.allocate`` / ``allocate_power``, answers through
``services.qa.service.ask``. Each trial gets its own SQLite file and Milvus collection prefix
and is dropped afterwards.

A trial ingests M0 (round 0), the candidates' pilots (round 1, candidate collection), runs the
GAE exam, then ingests every other candidate frame once (round 1) so that the QA accuracy of any
selection is ``/ask`` restricted to ``uav_ids`` = M0 ∪ selection. Two-timescale (Town05):
selection from channel statistics (expected gains), then minimal-power re-allocation on each
instantaneous channel snapshot with the set fixed; a UAV whose delivered bits by the deadline
fall short of its payload is *incomplete* and its memory does not count.
"""

from __future__ import annotations

import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from services.config import Settings
from services.demo.evaluation import (
    METHODS,
    MethodResult,
    evenly_spaced,
    method_result,
    qa_accuracy,
    semcom_similarity,
)
from services.orchestrator.fleet import stable_seed

Progress = Callable[[str], None]


class CachedEncoder:
    """The embedder with a caption → vector cache: simulator captions repeat a lot (a Town04
    scenario has ≈ 1.9k distinct captions in 10.5k frames), and every trial re-embeds them."""

    def __init__(self, embedder: Any) -> None:
        self.inner = embedder
        self.dim = embedder.dim
        self._cache: dict[str, np.ndarray] = {}
        self._lock = threading.Lock()

    def encode(self, texts: Sequence[str]) -> np.ndarray:
        with self._lock:
            missing = list(dict.fromkeys(t for t in texts if t not in self._cache))
            if missing:
                vecs = self.inner.encode(missing)
                for t, v in zip(missing, vecs, strict=True):
                    self._cache[t] = v
            if not texts:
                return np.zeros((0, self.dim), dtype=np.float32)
            return np.stack([self._cache[t] for t in texts]).astype(np.float32)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


@dataclass
class Env:
    """What every trial shares: one Milvus Lite server, one embedding model, a work dir."""

    work: Path
    milvus_uri: str
    encoder: CachedEncoder
    _server: Any = None

    @classmethod
    def start(cls, work: Path | None = None) -> Env:
        from services.embedding import Embedder
        from services.memory.server import MilvusLiteServer, free_port

        root = Path(work or tempfile.mkdtemp(prefix="laqa-bench-"))
        root.mkdir(parents=True, exist_ok=True)
        server = MilvusLiteServer(data_dir=root / "milvus", port=free_port())
        server.start(log_path=root / "milvus.log")
        return cls(
            work=root, milvus_uri=server.uri, encoder=CachedEncoder(Embedder()), _server=server
        )

    def stop(self) -> None:
        if self._server is not None:
            self._server.stop()


@dataclass
class Trial:
    """One scenario realisation after the exam: everything the methods are compared on."""

    preset: str
    seed: int
    scenario: Any
    ids: list[str]
    m0: list[str]
    scores: dict[str, float]
    qoms: dict[str, float]
    eta: dict[str, float]
    payload_bits: dict[str, float]
    pilot_bits: dict[str, float]
    coverage_m2: dict[str, float]
    similarity: dict[str, float]
    h: np.ndarray  # (K, N) static / pre-flight snapshot
    questions: list[dict[str, Any]]
    ask: Callable[[Sequence[str]], tuple[float, dict[str, float]]]
    close: Callable[[], None]
    timings_s: dict[str, float] = field(default_factory=dict)
    verdicts: Callable[[Sequence[str]], list[bool]] | None = None
    exam_records: dict[str, list[dict[str, Any]]] = field(default_factory=dict)

    @property
    def comm(self) -> Any:
        return self.scenario.manifest.comm


# ------------------------------------------------------------------------------------------
# a trial
# ------------------------------------------------------------------------------------------


def _frame_inputs(frames: Sequence[Any]) -> list[Any]:
    from services.ingestion.schemas import FrameMeta
    from services.ingestion.service import FrameInput

    return [
        FrameInput(
            meta=FrameMeta(
                index=f.index,
                time=f.time,
                pose=list(f.pose),
                caption=f.caption,
                payload_bits=int(f.payload_bits),
            ),
            field=f"frames[{i}]",
        )
        for i, f in enumerate(frames)
    ]


def pilots_of(frames: Sequence[Any], *, uav_id: str, count: int, round_id: int) -> list[Any]:
    """The same random pilot choice as the orchestrator's simulated fleet."""
    n = min(count, len(frames))
    rng = np.random.default_rng(stable_seed("pilots", round_id, uav_id))
    return [frames[i] for i in np.sort(rng.choice(len(frames), size=n, replace=False))]


def run_trial(
    env: Env,
    *,
    preset: str,
    seed: int,
    n_uavs: int = 10,
    frames_per_uav: int | None = None,
    platform_caps: dict[str, int] | None = None,
    questions_per_uav: int = 10,
    pilots_per_uav: int = 10,
    m0_size: int | None = None,
    eta_prior: str = "data_size",
    progress: Progress | None = None,
) -> Trial:
    """Simulate, ingest M0 and pilots, run the GAE exam, ingest the remaining candidates.

    ``platform_caps`` keeps only the first N frames of every UAV of a platform (Table VI's
    fixed-wing workloads);
    ``m0_size`` draws M0 at random (Town05: 3 UAVs) instead of the manifest's choice.
    """
    from services.db.migrate import upgrade
    from services.db.session import make_engine, session_scope
    from services.gae import service as gae
    from services.gae.priors import belief_map_prior, rescue_belief_map
    from services.gae.schemas import ExamCreate
    from services.ingestion import service as ingestion
    from services.ingestion.schemas import UavCreate
    from services.memory.client import connect
    from services.memory.store import MemoryStore
    from services.qa import service as qa
    from services.qa.schemas import AskRequest
    from services.simulator.generate import generate_scenario

    say = progress or (lambda _m: None)
    t: dict[str, float] = {}
    t0 = time.perf_counter()
    sc = generate_scenario(preset, seed=seed, n_uavs=n_uavs, frames_per_uav=frames_per_uav)
    frames = {u.id: sc.frames_of(u.id) for u in sc.uavs}
    for u in sc.uavs:
        cap = (platform_caps or {}).get(u.platform)
        if cap is not None:
            frames[u.id] = frames[u.id][:cap]
    ids = [u.id for u in sc.uavs]
    if m0_size is not None:
        rng = np.random.default_rng(stable_seed("m0", preset, seed))
        m0 = sorted(rng.choice(ids, size=m0_size, replace=False).tolist(), key=ids.index)
    else:
        m0 = [u for u in sc.manifest.initial_memory_uavs if u in ids]
    t["simulate"] = time.perf_counter() - t0

    tag = "b" + uuid.uuid4().hex[:10]
    settings = Settings(
        data_dir=env.work / tag,
        milvus_uri=env.milvus_uri,
        milvus_collection_prefix=tag,
    )
    upgrade(settings.database_url)
    engine = make_engine(settings.database_url)
    store = MemoryStore(connect(settings), dim=env.encoder.dim, prefix=tag)
    store.ensure_collections()
    from services.blobs import get_blob_store

    ctx = ingestion.IngestContext(
        store=store, embedder=env.encoder, blobs=get_blob_store(settings), settings=settings
    )

    def ingest(uav_id: str, rows: Sequence[Any], *, target: str, round_id: int) -> None:
        for i in range(0, len(rows), 1000):
            with session_scope(engine) as s:
                ingestion.ingest_frames(
                    s,
                    ctx,
                    uav_id=uav_id,
                    items=_frame_inputs(rows[i : i + 1000]),
                    target=target,  # type: ignore[arg-type]
                    round_id=round_id,
                )

    t0 = time.perf_counter()
    with session_scope(engine) as s:
        for u in sc.uavs:
            ingestion.upsert_uav(s, data=UavCreate(id=u.id, platform=u.platform))
    for u in m0:
        ingest(u, frames[u], target="global", round_id=0)
    t["ingest M0"] = time.perf_counter() - t0
    say(f"{preset} seed {seed}: M0 {m0} ingested")

    t0 = time.perf_counter()
    pilot_bits: dict[str, float] = {}
    for u in ids:
        p = pilots_of(frames[u], uav_id=u, count=pilots_per_uav, round_id=1)
        ingest(u, p, target="candidate", round_id=1)
        pilot_bits[u] = float(sum(f.payload_bits for f in p))
    payload = {u: float(sum(f.payload_bits for f in frames[u])) for u in ids}
    if eta_prior == "rescue":
        boxes = sc.world.building_boxes()
        centres = np.column_stack(
            [(boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2]
        )
        x0, y0, x1, y1 = sc.world.bounds
        grid = rescue_belief_map(centres, extent_m=(x0, x1, y0, y1), shape=(60, 60))
        routes = {u: np.array([f.pose[:2] for f in frames[u]]) for u in ids}
        eta = belief_map_prior(routes, grid, extent_m=(x0, x1, y0, y1))
    else:
        total = sum(payload.values())
        eta = {u: payload[u] / total for u in ids}
    with session_scope(engine) as s:
        exam, _ = gae.create_exam(
            s,
            data=ExamCreate(
                round_id=1,
                uav_ids=ids,
                questions_per_uav=questions_per_uav,
                eta_prior={u: float(eta[u]) for u in ids},
            ),
            settings=settings,
        )
        exam_id = exam.id
    with session_scope(engine) as s:
        summary = gae.run_exam(s, store, env.encoder, exam_id=exam_id, settings=settings)
    by_id = {r["uav_id"]: r for r in summary["uavs"]}
    with session_scope(engine) as s:
        view = gae.exam_view(s, gae.get_exam(s, exam_id))
    exam_records = {u["uav_id"]: u.get("records", []) for u in view["uavs"]}
    t["exam"] = time.perf_counter() - t0
    say(f"{preset} seed {seed}: exam done")

    t0 = time.perf_counter()
    for u in ids:
        if u not in m0:
            ingest(u, frames[u], target="global", round_id=1)
    t["ingest candidates"] = time.perf_counter() - t0

    sample = {u: [f.caption for f in evenly_spaced(frames[u], 25)] for u in ids}
    mem_caps = [f.caption for u in m0 for f in evenly_spaced(frames[u], 200)]
    similarity = semcom_similarity(env.encoder.encode, sample, mem_caps)
    questions = [
        {"id": q.id, "type": q.type, "question": q.question, "expected": q.expected}
        for q in sc.questions
    ]
    cache: dict[tuple[str, ...], tuple[float, dict[str, float], list[bool]]] = {}

    def verdicts(uav_ids: Sequence[str]) -> list[bool]:
        """Per-question correctness of M0 ∪ ``uav_ids`` (in question order)."""
        ask(uav_ids)
        return cache[tuple(sorted(set(uav_ids)))][2]

    def ask(uav_ids: Sequence[str]) -> tuple[float, dict[str, float]]:
        key = tuple(sorted(set(uav_ids)))
        if key not in cache:
            if not key:
                acc, per, ok = qa_accuracy(questions, lambda q: {})
            else:

                def one(q: dict[str, Any]) -> dict[str, Any]:
                    with session_scope(engine) as s:
                        r = qa.ask(
                            s,
                            store=store,
                            embedder=env.encoder,
                            settings=settings,
                            request=AskRequest(question=q["question"], uav_ids=list(key)),
                        )
                        return r.model_dump()

                acc, per, ok = qa_accuracy(questions, one)
            cache[key] = (acc, per, ok)
        return cache[key][0], cache[key][1]

    def close() -> None:
        store.drop_collections()
        engine.dispose()

    ch = sc.channels
    h = np.asarray(ch.h)[[ch.uav_ids.index(u) for u in ids]]
    return Trial(
        preset=preset,
        seed=seed,
        scenario=sc,
        ids=ids,
        m0=m0,
        scores={u: float(by_id[u]["score"]) for u in ids},
        qoms={u: float(by_id[u]["qom"]) for u in ids},
        eta={u: float(by_id[u].get("eta", eta[u])) for u in ids},
        payload_bits=payload,
        pilot_bits=pilot_bits,
        coverage_m2={u.id: float(u.coverage_m2) for u in sc.uavs},
        similarity=similarity,
        h=h,
        questions=questions,
        ask=ask,
        close=close,
        timings_s=t,
        verdicts=verdicts,
        exam_records=exam_records,
    )


# ------------------------------------------------------------------------------------------
# methods on a trial
# ------------------------------------------------------------------------------------------


def allocation_request(
    trial: Trial,
    *,
    solver: str,
    gains: np.ndarray,
    p_sum_w: float | None = None,
    deadline_s: float | None = None,
    noise_power_w: float | None = None,
    mu: float | None = None,
) -> Any:
    from services.allocation.schemas import AllocateRequest

    c = trial.comm
    return AllocateRequest(
        uavs=[
            {
                "id": u,
                "qom": trial.qoms[u],
                "eta": trial.eta[u],
                "payload_bits": trial.payload_bits[u],
                "pilot_bits": trial.pilot_bits[u],
                "gae_score": trial.scores[u],
                "coverage_m2": trial.coverage_m2[u],
                "similarity": trial.similarity[u],
            }
            for u in trial.ids
        ],
        channel={"gains": np.asarray(gains).tolist()},
        bandwidth_hz=c.bandwidth_hz,
        noise_power_w=noise_power_w or c.noise_power_w,
        deadline_s=deadline_s or c.collection_time_s,
        p_max_w=c.power_max_w,
        p_sum_w=p_sum_w or c.power_sum_w,
        solver=solver,
        mu=mu,
    )


def gains_of(h: np.ndarray, receiver: str, noise_power_w: float) -> np.ndarray:
    from services.allocation.channel import effective_gains

    return effective_gains(h, receiver, noise_power_w)


def mean_path_gain(h_series: np.ndarray) -> np.ndarray:
    """Large-scale gain of each link averaged over the mission, from its channel snapshots.

    The planned trajectories fix distances and blockage before the flight; averaging the
    per-antenna power over all snapshots (S, K, N) → (K,) gives the statistic the slow
    timescale selects on, rather than the one instant at take-off (a link blocked at t = 0
    would otherwise look hopeless for the whole mission and stretch the pilot phase).
    """
    return np.mean(np.abs(np.asarray(h_series)) ** 2, axis=(0, 2))


def statistical_gains(path_gain: np.ndarray, n_antennas: int) -> np.ndarray:
    """Expected MRC gains from large-scale fading only (the pre-flight channel statistics).

    E‖h_k‖² = N·g_k and E|h_kᴴh_j|²/‖h_k‖² ≈ g_j for independent Rayleigh vectors.
    Shapes: path_gain (K,) → (K, K).
    """
    g = np.asarray(path_gain, dtype=float)
    out = np.tile(g[None, :], (g.size, 1))
    np.fill_diagonal(out, n_antennas * g)
    return out


def evaluate_methods(
    trial: Trial,
    *,
    methods: Sequence[tuple[str, str]] = METHODS,
    gains: np.ndarray | None = None,
    with_qa: bool = True,
    **overrides: Any,
) -> list[MethodResult]:
    """Every method on the trial's exam scores and channel; QA over M0 ∪ selection."""
    from services.allocation.service import allocate

    c = trial.comm
    g = gains if gains is not None else gains_of(trial.h, c.receiver, c.noise_power_w)
    out = []
    for name, solver in methods:
        resp = allocate(allocation_request(trial, solver=solver, gains=g, **overrides))
        r = method_result(
            name, solver, resp.model_dump(), ids=trial.ids, scores=trial.scores, qoms=trial.qoms
        )
        if with_qa:
            r.qa_accuracy, r.per_type = trial.ask(list(trial.m0) + r.selected)
        out.append(r)
    return out


def _drop_priority(trial: Trial, solver: str) -> dict[str, float]:
    """What a method gives up first when a snapshot cannot carry its whole set.

    Each method keeps its own notion of value on the fast timescale: MemCen and Greedy the GAE
    value, SenCen coverage, SemCom dissimilarity to M0, ComCen / FairCen the link itself (the
    statistical gain, so the weakest link goes first). Only the order matters.
    """
    if solver in ("sencen",):
        return {u: trial.coverage_m2[u] for u in trial.ids}
    if solver in ("semcom",):
        return {u: 1.0 - trial.similarity[u] for u in trial.ids}
    if solver in ("comcen", "faircen"):
        ch = trial.scenario.channels
        return {u: float(np.asarray(ch.path_gain)[ch.uav_ids.index(u)]) for u in trial.ids}
    return {u: trial.eta[u] * trial.qoms[u] for u in trial.ids}


def two_timescale(
    trial: Trial,
    *,
    methods: Sequence[tuple[str, str]],
    with_qa: bool = True,
) -> list[MethodResult]:
    """Select from channel statistics, then re-allocate power on every channel snapshot.

    Slow timescale: the method's decision on the expected gains; its set is the UAVs that
    decision delivers (FairCen's equal-rate powers may deliver none). Fast timescale: at each
    snapshot t the set stays fixed and gets minimal powers for the rate that finishes each
    UAV's *remaining* bits by the deadline (remaining / (T − t)), so a UAV that fell behind
    during a blockage catches up later; when a snapshot cannot carry the whole set, the
    method's own lowest-priority members pause (:func:`_drop_priority`). Delivered bits
    integrate each snapshot's rate until the next one (the last holds until the deadline).
    Incomplete uploads are dropped from the memory and from the UAV count.
    """
    from services.allocation.schemas import PowerRequest
    from services.allocation.service import allocate, allocate_power

    sc, c = trial.scenario, trial.comm
    ch = sc.channels
    rows = [ch.uav_ids.index(u) for u in trial.ids]
    times = np.asarray(ch.times_s) if ch.is_dynamic else np.array([0.0])
    series = np.asarray(ch.h_series)[:, rows] if ch.is_dynamic else trial.h[None]
    stats = statistical_gains(mean_path_gain(series), int(series.shape[-1]))
    deadline = float(c.collection_time_s)
    out = []
    for name, solver in methods:
        req = allocation_request(trial, solver=solver, gains=stats)
        dec = allocate(req)
        sel = [u for u in dec.selected if u in set(dec.delivered)]
        t_pilot = float(dec.pilot_time_s)
        need = {u: trial.payload_bits[u] - trial.pilot_bits[u] for u in trial.ids}
        left = dict(need)
        rate_sum: list[float] = []
        prio = _drop_priority(trial, solver)
        if sel:
            starts = np.maximum(times, t_pilot)
            ends = np.append(starts[1:], deadline)
            for s_idx in range(len(times)):
                dt = float(max(ends[s_idx] - starts[s_idx], 0.0))
                t_now = float(starts[s_idx])
                if dt <= 0 or t_now >= deadline:
                    continue
                g = gains_of(series[s_idx], c.receiver, c.noise_power_w)
                body = allocation_request(trial, solver=solver, gains=g).model_dump()
                for row in body["uavs"]:
                    u = row["id"]
                    # remaining bits by the deadline: λ = left / ((T − t) B)
                    row["payload_bits"] = row["pilot_bits"] + max(left[u], 0.0)
                    row["qom"], row["eta"] = max(prio[u], 0.0) + 1e-12, 1.0
                body["pilot_time_s"] = t_now
                pr = allocate_power(PowerRequest(**body, selected=sel))
                for u in sel:
                    left[u] -= float(pr.rate_bps.get(u, 0.0)) * dt
                rate_sum.append(float(sum(pr.rate_bps.get(u, 0.0) for u in sel)))
        complete = [u for u in sel if left[u] <= need[u] * 1e-5]
        r = MethodResult(
            name=name,
            solver=solver,
            selected=complete,
            sum_score=float(sum(trial.scores[u] for u in complete)),
            sum_qom=float(sum(trial.qoms[u] for u in complete)),
            sum_rate_bps=float(np.mean(rate_sum)) if rate_sum else 0.0,
            feasible=len(complete) == len(dec.selected),
        )
        if with_qa:
            r.qa_accuracy, r.per_type = trial.ask(list(trial.m0) + complete)
        out.append(r)
    return out


def mu_region(trial: Trial, mus: Sequence[float]) -> list[dict[str, float]]:
    """Fig. 8(a): the accuracy–rate operating points of problem Q over μ."""
    from services.allocation.service import allocate

    c = trial.comm
    g = gains_of(trial.h, c.receiver, c.noise_power_w)
    pts = []
    for mu in mus:
        resp = allocate(allocation_request(trial, solver="pso", gains=g, mu=float(mu)))
        acc, _ = trial.ask(list(trial.m0) + list(resp.selected))
        pts.append(
            {
                "mu": float(mu),
                "qa_accuracy": acc,
                "sum_rate_bps": float(resp.sum_rate_bps),
                "uavs": len(resp.selected),
            }
        )
    return pts


def psum_sweep(trial: Trial, p_sums_w: Sequence[float]) -> dict[float, list[MethodResult]]:
    """Fig. 8(b)–(d): sum GAE score, UAVs and sum rate per method as P_sum varies."""
    methods = [m for m in METHODS if m[1] != "remember"]
    return {
        float(p): evaluate_methods(trial, methods=methods, with_qa=False, p_sum_w=float(p))
        for p in p_sums_w
    }


def receiver_sweep(
    trial: Trial, deadlines_s: Sequence[float], *, noise_power_w: float = 1e-12
) -> dict[str, dict[float, dict[str, float]]]:
    """Fig. 10: MemCen with MRC vs IRC gains at σ² = −90 dBm over the deadline T."""
    from services.allocation.service import allocate

    out: dict[str, dict[float, dict[str, float]]] = {}
    for receiver in ("mrc", "irc"):
        g = gains_of(trial.h, receiver, noise_power_w)
        out[receiver] = {}
        for t in deadlines_s:
            resp = allocate(
                allocation_request(
                    trial, solver="pso", gains=g, deadline_s=float(t), noise_power_w=noise_power_w
                )
            )
            sel = list(resp.selected)
            out[receiver][float(t)] = {
                "sum_score": float(sum(trial.scores[u] for u in sel)),
                "data_gbit": float(sum(trial.payload_bits[u] for u in sel)) / 1e9,
                "uavs": float(len(sel)),
            }
    return out
