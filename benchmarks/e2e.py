"""End-to-end evaluation in process (``laqa bench``): the paper's Tables III, V, VI, Fig. 8, 10.

Same code paths as the services, without HTTP: frames go through
``services.ingestion.service.ingest_frames`` into a real Milvus Lite server, exams through
``services.gae.service.create_exam`` / ``run_exam``, decisions through
``services.allocation.service.allocate`` / ``allocate_power``, answers through
``services.qa.service.ask``. Each trial gets its own SQLite file and Milvus collection prefix
and is dropped afterwards.

A trial ingests M0 (round 0), the candidates' pilots (round 1, candidate collection), runs the
GAE exam, then ingests every other candidate frame once (round 1) so that the QA accuracy of any
selection is ``/ask`` restricted to ``uav_ids`` = M0 ∪ selection. Town05's two timescales
live in :mod:`benchmarks.town05`.
"""

from __future__ import annotations

import os
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.trial_steps import (
    TrialDb,
    eta_of,
    exam_round,
    make_ask,
    make_reexam,
    question_sets,
    similarity_to_m0,
    simulate_fleet,
)
from demo.evaluation import METHODS, MethodResult, method_result
from services.config import get_settings

Progress = Callable[[str], None]


class CachedEncoder:
    """The embedder with a caption → vector cache: simulator captions repeat a lot (a Town04
    scenario has ≈ 1.9k distinct captions in 10.5k frames), and every trial re-embeds them."""

    def __init__(self, embedder: Any) -> None:
        self.inner = embedder
        self.dim = embedder.dim
        self._cache: dict[str, np.ndarray] = {}
        self._lock = threading.Lock()
        self.stats = {"texts": 0, "encoded": 0, "encode_s": 0.0}  # where a bench's time goes

    def encode(self, texts: Sequence[str]) -> np.ndarray:
        with self._lock:
            missing = list(dict.fromkeys(t for t in texts if t not in self._cache))
            self.stats["texts"] += len(texts)
            if missing:
                t0 = time.perf_counter()
                vecs = self.inner.encode(missing)
                self.stats["encode_s"] += time.perf_counter() - t0
                self.stats["encoded"] += len(missing)
                for t, v in zip(missing, vecs, strict=True):
                    self._cache[t] = v
            if not texts:
                return np.zeros((0, self.dim), dtype=np.float32)
            return np.stack([self._cache[t] for t in texts]).astype(np.float32)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


def bench_embedding_cache() -> Path | None:
    """Where benchmark runs keep caption vectors: ``$LAQA_BENCH_EMBEDDING_CACHE`` (``off``:
    none), default ``~/.cache/laqa/bench-embeddings.sqlite``.

    A Town05 trial has ≈ 11k distinct captions in 14k frames and embedding them was most of
    its time; every rerun of a seed (``--quick``'s seeds 0–2, a development seed) and ≈ 30 %
    of a fresh seed's captions were embedded before. The vectors are the same model's, stored
    as float32 (:mod:`services.embedding.cache`), so what a trial measures does not change.
    """
    raw = os.environ.get("LAQA_BENCH_EMBEDDING_CACHE", "~/.cache/laqa/bench-embeddings.sqlite")
    return None if raw.strip().lower() in ("", "off") else Path(raw).expanduser()


def _embedder_settings(cache: Path | None) -> Any:
    """The product's settings with the product's SQL caption cache on ``cache`` (or none)."""
    s = get_settings().model_copy(update={"embedding_cache": "off"})
    if cache is None:
        return s
    import fcntl

    from services.db.migrate import upgrade

    cache.parent.mkdir(parents=True, exist_ok=True)
    url = f"sqlite:///{cache}"
    # runs started together must not migrate one file at once (alembic's batch copy races)
    with open(cache.with_name(cache.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        upgrade(url)
    return s.model_copy(update={"embedding_cache": "sql", "database_url": url})


@dataclass
class Env:
    """What every trial shares: one Milvus Lite server, one embedding model, a work dir."""

    work: Path
    milvus_uri: str
    encoder: CachedEncoder
    _server: Any = None

    @classmethod
    def start(
        cls,
        work: Path | None = None,
        *,
        embedding_cache: Path | None = None,
        embedding_model: str | None = None,
    ) -> Env:
        """Start Milvus Lite and the product's embedder (``embedding_model``: another one, for
        Table VIII); ``embedding_cache`` (default :func:`bench_embedding_cache`) keeps caption
        vectors across runs, keyed by model."""
        from services.embedding import get_embedder
        from services.memory.server import MilvusLiteServer, free_port

        root = Path(work or tempfile.mkdtemp(prefix="laqa-bench-"))
        root.mkdir(parents=True, exist_ok=True)
        server = MilvusLiteServer(data_dir=root / "milvus", port=free_port())
        server.start(log_path=root / "milvus.log")
        # The product's embedder, torch threads included (``torch_threads``, 1 by default):
        # a bare ``Embedder()`` kept torch's 2 spin-waiting threads, 16 vs 25 captions/s at
        # load 9-11 on the shared 2-core host (docs/reproducing-the-paper.md, campus cost).
        s = _embedder_settings(embedding_cache or bench_embedding_cache())
        if embedding_model:
            s = s.model_copy(update={"embedding_model": embedding_model})
        return cls(
            work=root,
            milvus_uri=server.uri,
            encoder=CachedEncoder(get_embedder(s)),
            _server=server,
        )

    def stop(self) -> None:
        if self._server is not None:
            self._server.stop()


QUESTION_SETS = ("scene", "rescue", "field")
"""``field``: the scene's presence and where questions only (§VI: ten of each a trial)."""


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
    ask: Callable[..., tuple[float, dict[str, float]]]  # (uav_ids, qset=None)
    close: Callable[[], None]
    timings_s: dict[str, float] = field(default_factory=dict)
    verdicts: Callable[..., list[bool]] | None = None  # (uav_ids, qset=None)
    exam_records: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    reexam: Callable[..., dict[str, Any]] | None = None  # run_trial: exam with other pilots
    # per question set: indices of the absent-object and needs-aggregation questions
    subsets: dict[str, dict[str, list[int]]] = field(default_factory=dict)
    question_set: str = "scene"

    @property
    def comm(self) -> Any:
        return self.scenario.manifest.comm


# ------------------------------------------------------------------------------------------
# a trial
# ------------------------------------------------------------------------------------------


def question_subsets(
    questions: Sequence[dict[str, Any]], objects: Sequence[Any], m0: Sequence[str]
) -> dict[str, list[int]]:
    """Indices of the absent-object and the needs-aggregation questions (``prereg.md``).

    Absent: a presence question about a label nowhere in the scene. Needs aggregation: the
    answer is not in M0's ground truth: for presence / where no M0 UAV saw the object, for
    which / when some UAV outside M0 saw it. Ground truth, for scoring only.
    """
    seen = {o.id: set(o.seen_by) for o in objects}
    mem = set(m0)
    absent, agg = [], []
    for i, q in enumerate(questions):
        oid = q.get("object_id")
        if oid is None:
            if q["type"] == "yes_no":
                absent.append(i)
            continue
        by = seen.get(oid, set())
        if q["type"] in ("which", "when"):
            if by - mem:
                agg.append(i)
        elif not (by & mem):
            agg.append(i)
    return {"absent": absent, "aggregation": agg}


def score_memory(trial: Trial, r: MethodResult, qset: str | None = None) -> None:
    """QA accuracy of M0 ∪ ``r.selected`` on all questions and on the two subsets."""
    ids = list(trial.m0) + list(r.selected)
    r.qa_accuracy, r.per_type = trial.ask(ids) if qset is None else trial.ask(ids, qset)
    if trial.verdicts is None:
        return
    ok = trial.verdicts(ids, qset)
    sub = trial.subsets.get(qset or trial.question_set, {})
    for key in ("absent", "aggregation"):
        idx = sub.get(key, [])
        acc = float(np.mean([ok[i] for i in idx])) if idx else None
        setattr(r, f"{key}_accuracy", acc)
        setattr(r, f"n_{key}", len(idx))


def run_trial(
    env: Env,
    *,
    preset: str,
    seed: int,
    n_uavs: int = 10,
    frames_per_uav: int | None = None,
    platform_caps: dict[str, int] | None = None,
    questions_per_uav: int = 10,
    total_questions: int | None = None,
    pilots_per_uav: int | None = None,
    pilot_ratio: float | None = None,
    pilot_sampling: str | None = None,
    m0_size: int | None = None,
    eta_prior: str = "data_size",
    question_set: str = "scene",
    progress: Progress | None = None,
    perception: str = "vlm",
    m0: Sequence[str] | None = None,
) -> Trial:
    """Simulate, ingest M0 and pilots, run the GAE exam, ingest the remaining candidates.

    ``platform_caps`` keeps only the first N frames of every UAV of a platform (Table VI's
    fixed-wing workloads);
    ``m0_size`` draws M0 at random (Town05: 3 UAVs) instead of the manifest's choice;
    ``m0`` names it (Fig. 14: each UAV's memory as M0 in turn).
    Pilots: ``pilots_per_uav`` frames if given, else ``pilot_ratio`` of each flight (default
    the ``gae_pilot_ratio`` setting), picked by ``pilot_sampling`` (default
    ``gae_pilot_sampling``), exactly as the simulated fleet of a round picks them.
    ``Trial.reexam`` runs a further exam on the same trial with other pilots.
    ``total_questions`` L splits the exam as L_k ≈ L·η_k (paper eq. gae) instead of
    ``questions_per_uav`` for every UAV.
    ``question_set`` picks what ``Trial.ask`` scores: ``"scene"`` the scenario's own questions
    (every object), ``"rescue"`` questions about the rescue targets only (Town05's mission,
    :func:`~simulator.questions.mission_questions`); ``Trial.ask(ids, "scene")``
    still scores the other set on the same memory.
    ``perception`` is the simulator's caption model (``"vlm"``, the default, or ``"clean"``).
    """
    if question_set not in QUESTION_SETS:
        raise ValueError(f"question_set must be one of {QUESTION_SETS}, got {question_set!r}")
    from services.db.session import session_scope
    from services.ingestion import service as ingestion
    from services.ingestion.schemas import UavCreate

    say = progress or (lambda _m: None)
    t: dict[str, float] = {}
    t0 = time.perf_counter()
    sc, frames, ids, drawn = simulate_fleet(
        preset,
        seed,
        n_uavs=n_uavs,
        frames_per_uav=frames_per_uav,
        platform_caps=platform_caps,
        m0_size=m0_size,
        perception=perception,
    )
    m0 = list(m0) if m0 is not None else drawn
    t["simulate"] = time.perf_counter() - t0
    db = TrialDb.open(env, "b" + uuid.uuid4().hex[:10])

    t0 = time.perf_counter()
    with session_scope(db.engine) as s:
        for u in sc.uavs:
            ingestion.upsert_uav(s, data=UavCreate(id=u.id, platform=u.platform))
    for u in m0:
        db.ingest(u, frames[u], target="global", round_id=0)
    t["ingest M0"] = time.perf_counter() - t0
    say(f"{preset} seed {seed}: M0 {m0} ingested ({t['ingest M0']:.0f} s)")

    t0 = time.perf_counter()
    payload = {u: float(sum(f.payload_bits for f in frames[u])) for u in ids}
    eta = eta_of(sc, frames, ids, payload, eta_prior)
    exam_with = partial(exam_round, env, db, frames, ids, eta, total_questions)
    first = exam_with(
        round_id=1,
        count=pilots_per_uav,
        ratio=pilot_ratio,
        sampling=pilot_sampling,
        questions=questions_per_uav,
    )
    t["exam"] = time.perf_counter() - t0
    say(f"{preset} seed {seed}: exam done ({t['exam']:.0f} s)")

    return _finish_trial(
        env,
        db,
        sc,
        frames,
        m0,
        first,
        payload,
        t,
        preset=preset,
        seed=seed,
        question_set=question_set,
        reexam=make_reexam(exam_with, questions_per_uav),
    )


def _finish_trial(
    env: Env,
    db: TrialDb,
    sc: Any,
    frames: dict[str, list[Any]],
    m0: list[str],
    first: dict[str, Any],
    payload: dict[str, float],
    t: dict[str, float],
    *,
    preset: str,
    seed: int,
    question_set: str,
    reexam: Callable[..., dict[str, Any]],
) -> Trial:
    """Ingest the remaining candidates, then the Trial with its question sets and scorers."""
    ids = [u.id for u in sc.uavs]
    t0 = time.perf_counter()
    for u in ids:
        if u not in m0:
            db.ingest(u, frames[u], target="global", round_id=1)
    t["ingest candidates"] = time.perf_counter() - t0

    similarity = similarity_to_m0(env, frames, ids, m0)
    sets = question_sets(sc, question_set, seed)
    subsets = {name: question_subsets(qs, sc.objects, m0) for name, qs in sets.items()}
    ask, verdicts = make_ask(env, db, sets, question_set)
    ch = sc.channels
    h = np.asarray(ch.h)[[ch.uav_ids.index(u) for u in ids]]
    return Trial(
        preset=preset,
        seed=seed,
        scenario=sc,
        ids=ids,
        m0=m0,
        scores=first["scores"],
        qoms=first["qoms"],
        eta=first["eta"],
        payload_bits=payload,
        pilot_bits=first["pilot_bits"],
        coverage_m2={u.id: float(u.coverage_m2) for u in sc.uavs},
        similarity=similarity,
        h=h,
        questions=sets[question_set],
        ask=ask,
        close=db.close,
        timings_s=t,
        verdicts=verdicts,
        exam_records=first["exam_records"],
        reexam=reexam,
        subsets=subsets,
        question_set=question_set,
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
    pilot_time_s: float | None = None,
    planned: dict[str, Any] | None = None,
) -> Any:
    """The trial's `/allocate` body for one solver and channel (overrides for sweeps);
    ``planned`` is the request's planned channel (``times_s``, ``gains``, ``policy``)."""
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
        pilot_time_s=pilot_time_s,
        planned=planned,
    )


def gains_of(h: np.ndarray, receiver: str, noise_power_w: float) -> np.ndarray:
    from services.allocation.channel import effective_gains

    return effective_gains(h, receiver, noise_power_w)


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
        resp = allocate(
            allocation_request(trial, solver=solver, gains=g, **overrides), get_settings()
        )
        r = method_result(
            name, solver, resp.model_dump(), ids=trial.ids, scores=trial.scores, qoms=trial.qoms
        )
        if with_qa:
            score_memory(trial, r)
        out.append(r)
    return out


def mu_region(
    trial: Trial, mus: Sequence[float], *, fine_grid: int = 1001
) -> dict[str, list[dict[str, Any]]]:
    """Fig. 8(a): the accuracy–rate region of problem Q and its μ-boundary.

    Problem Q maximises a weighted sum μΨ̄ + (1 − μ)R̄, so each μ picks a vertex of the convex
    hull of the candidate operating points; a coarse μ grid shows only the vertices whose
    μ-interval contains a grid value (two, when Σ η·QoM sits on one or two UAVs). So the
    candidate family is built once (``tradeoff.candidate_points``, the same family `/allocate`
    with ``mu`` searches), every candidate gets its QA accuracy (the region), the boundary is
    read off a ``fine_grid``-point μ grid (each distinct vertex with the μ-interval it wins),
    and ``mus`` gives the per-μ table. Returns ``{"points", "candidates", "boundary"}``.
    """
    from services.allocation.service import build_instance
    from services.allocation.tradeoff import best_for_mu, candidate_points, normalise

    c = trial.comm
    g = gains_of(trial.h, c.receiver, c.noise_power_w)
    inst = build_instance(allocation_request(trial, solver="pso", gains=g), get_settings())
    a, r, points = candidate_points(inst)

    def sel(p: Any) -> list[str]:
        return [inst.ids[i] for i in np.flatnonzero(p.mask)]

    def row(p: Any) -> dict[str, Any]:
        acc, _ = trial.ask(list(trial.m0) + sel(p))
        psi_bar, rate_bar = normalise(p, a, r)
        return {
            "qa_accuracy": acc,
            "sum_rate_bps": float(p.rate_bps),
            "psi": float(p.psi),
            "psi_bar": float(psi_bar),
            "rate_bar": float(rate_bar),
            "uavs": len(sel(p)),
            "selected": sel(p),
        }

    candidates = [row(p) for p in points]
    pts = []
    for mu in mus:
        p, _ = best_for_mu(points, a, r, float(mu))
        pts.append({"mu": float(mu), **row(p)})
    boundary: list[dict[str, Any]] = []
    for mu in np.linspace(0.0, 1.0, fine_grid):
        p, _ = best_for_mu(points, a, r, float(mu))
        key = sel(p)
        if boundary and boundary[-1]["selected"] == key:
            boundary[-1]["mu_max"] = float(mu)
        else:
            boundary.append({"mu_min": float(mu), "mu_max": float(mu), **row(p)})
    return {"points": pts, "candidates": candidates, "boundary": boundary}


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
    """Fig. 10: MemCen with MRC vs IRC gains at σ² = −90 dBm over the deadline T.

    Same trial, exam scores and channel vectors for both receivers; only the beamformer (and
    so the effective gains) differs. Which T values separate them is a property of the
    channel: see ``tables.DEADLINES_S``.
    """
    from services.allocation.service import allocate

    out: dict[str, dict[float, dict[str, float]]] = {}
    for receiver in ("mrc", "irc"):
        g = gains_of(trial.h, receiver, noise_power_w)
        out[receiver] = {}
        for t in deadlines_s:
            resp = allocate(
                allocation_request(
                    trial, solver="pso", gains=g, deadline_s=float(t), noise_power_w=noise_power_w
                ),
                get_settings(),
            )
            # "successfully delivered" (Fig. 10(d)): uploads that complete at these powers
            sel = [u for u in resp.selected if u in set(resp.delivered)]
            out[receiver][float(t)] = {
                "sum_score": float(sum(trial.scores[u] for u in sel)),
                "data_gbit": float(sum(trial.payload_bits[u] for u in sel)) / 1e9,
                "uavs": float(len(sel)),
            }
    return out
