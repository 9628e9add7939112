"""The steps of one end-to-end trial (:func:`benchmarks.e2e.run_trial`), one function each.

Simulate the fleet, open the trial's own SQLite file and Milvus collections, ingest, run a
GAE exam round, build the question sets and the cached ``/ask`` scorer.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from demo.evaluation import evenly_spaced, qa_accuracy, semcom_similarity
from services.config import Settings
from services.orchestrator.fleet import choose_pilots, stable_seed

if TYPE_CHECKING:
    from benchmarks.e2e import Env


def frame_inputs(frames: Sequence[Any]) -> list[Any]:
    """Simulator frames as the ingestion service's inputs (metadata only)."""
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


def simulate_fleet(
    preset: str,
    seed: int,
    *,
    n_uavs: int,
    frames_per_uav: int | None,
    platform_caps: dict[str, int] | None,
    m0_size: int | None,
    perception: str,
) -> tuple[Any, dict[str, list[Any]], list[str], list[str]]:
    """The scenario, each UAV's (capped) frames, the UAV ids and M0, as the trial uses them."""
    from simulator.generate import generate_scenario

    sc = generate_scenario(
        preset, seed=seed, n_uavs=n_uavs, frames_per_uav=frames_per_uav, perception=perception
    )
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
    return sc, frames, ids, m0


@dataclass
class TrialDb:
    """A trial's own settings, SQLite engine, Milvus store and ingestion context."""

    settings: Settings
    engine: Any
    store: Any
    ctx: Any

    @classmethod
    def open(cls, env: Env, tag: str) -> TrialDb:
        """Migrate a fresh SQLite file and create the ``tag``-prefixed collections."""
        from services.blobs import get_blob_store
        from services.db.migrate import upgrade
        from services.db.session import make_engine
        from services.ingestion import service as ingestion
        from services.memory.client import connect
        from services.memory.store import MemoryStore

        settings = Settings(
            data_dir=env.work / tag,
            milvus_uri=env.milvus_uri,
            milvus_collection_prefix=tag,
        )
        upgrade(settings.database_url)
        engine = make_engine(settings.database_url)
        store = MemoryStore(connect(settings), dim=env.encoder.dim, prefix=tag)
        store.ensure_collections()
        ctx = ingestion.IngestContext(
            store=store, embedder=env.encoder, blobs=get_blob_store(settings), settings=settings
        )
        return cls(settings=settings, engine=engine, store=store, ctx=ctx)

    def ingest(self, uav_id: str, rows: Sequence[Any], *, target: str, round_id: int) -> None:
        """Ingest ``rows`` of one UAV in batches of 1000 frames."""
        from services.db.session import session_scope
        from services.ingestion import service as ingestion

        for i in range(0, len(rows), 1000):
            with session_scope(self.engine) as s:
                ingestion.ingest_frames(
                    s,
                    self.ctx,
                    uav_id=uav_id,
                    items=frame_inputs(rows[i : i + 1000]),
                    target=target,  # type: ignore[arg-type]
                    round_id=round_id,
                )

    def close(self) -> None:
        """Drop the trial's collections and its engine."""
        self.store.drop_collections()
        self.engine.dispose()


def eta_of(
    sc: Any,
    frames: dict[str, list[Any]],
    ids: Sequence[str],
    payload: dict[str, float],
    eta_prior: str,
) -> dict[str, float]:
    """The exam's η prior: the rescue belief map over the routes, or the data-size share."""
    from services.gae.priors import belief_map_prior, footprint_points, rescue_belief_map

    if eta_prior == "rescue":
        # distance to walls, not to building centres: by centres the urban routes hold 32 % of
        # the rescue prior on seeds 0-5, by walls 17 % (the paper's rescue map: 6 %)
        walls = footprint_points(sc.world.building_boxes())
        x0, y0, x1, y1 = sc.world.bounds
        grid = rescue_belief_map(walls, extent_m=(x0, x1, y0, y1), shape=(60, 60))
        routes = {u: np.array([f.pose[:2] for f in frames[u]]) for u in ids}
        return belief_map_prior(routes, grid, extent_m=(x0, x1, y0, y1))
    total = sum(payload.values())
    return {u: payload[u] / total for u in ids}


def exam_round(
    env: Env,
    db: TrialDb,
    frames: dict[str, list[Any]],
    ids: Sequence[str],
    eta: dict[str, float],
    total_questions: int | None,
    *,
    round_id: int,
    count: int | None,
    ratio: float | None,
    sampling: str | None,
    questions: int,
) -> dict[str, Any]:
    """Pilots of every UAV (candidate round ``round_id``), then the GAE exam against M0."""
    from services.db.session import session_scope
    from services.gae import service as gae
    from services.gae.schemas import ExamCreate
    from services.llm import get_llm

    settings = db.settings
    ratio = settings.gae_pilot_ratio if count is None and ratio is None else ratio
    sampling = sampling or settings.gae_pilot_sampling
    bits: dict[str, float] = {}
    for u in ids:
        if sampling == "keyframe":  # server-side novelty sampling (Town04's Fig. 15 key frames)
            p = keyframe_pilots(env, frames[u], count=count, ratio=ratio)
        else:  # the orchestrator's simulated fleet picks the same frames
            p = choose_pilots(
                frames[u], uav_id=u, round_id=round_id, count=count, ratio=ratio, sampling=sampling
            )
        db.ingest(u, p, target="candidate", round_id=round_id)
        bits[u] = float(sum(f.payload_bits for f in p))
    with session_scope(db.engine) as s:
        exam, _ = gae.create_exam(
            s,
            data=ExamCreate(
                round_id=round_id,
                uav_ids=ids,
                questions_per_uav=None if total_questions else questions,
                total_questions=total_questions,
                eta_prior={u: float(eta[u]) for u in ids},
                memory_version=0,
            ),
            settings=settings,
        )
        exam_id = exam.id
    llm = get_llm(settings)  # None for the extractive examinee; the worker passes it alike
    with session_scope(db.engine) as s:
        summary = gae.run_exam(
            s, db.store, env.encoder, exam_id=exam_id, settings=settings, llm=llm
        )
    by_id = {r["uav_id"]: r for r in summary["uavs"]}
    with session_scope(db.engine) as s:
        view = gae.exam_view(s, gae.get_exam(s, exam_id))
    return {
        "scores": {u: float(by_id[u]["score"]) for u in ids},
        "qoms": {u: float(by_id[u]["qom"]) for u in ids},
        "pilot_bits": bits,
        "eta": {u: float(by_id[u].get("eta", eta[u])) for u in ids},
        "exam_records": {u["uav_id"]: u.get("records", []) for u in view["uavs"]},
    }


def keyframe_pilots(
    env: Env, frames: Sequence[Any], *, count: int | None, ratio: float | None
) -> list[Any]:
    """Greedy caption-novelty key frames (``services.gae.pilots.sample_keyframes``) of a flight,
    on the product's embedding model; returned in flight order."""
    from services.gae.pilots import CandidateFrame, sample_keyframes

    rows = [
        CandidateFrame(frame_id=i, uav_id="", index=int(f.index), time=float(f.time),
                       pose=tuple(float(v) for v in f.pose),  # type: ignore[arg-type]
                       caption=f.caption or "")
        for i, f in enumerate(frames)
    ]  # fmt: skip
    emb = env.encoder.encode([r.caption for r in rows])
    return [frames[r.frame_id] for r in sample_keyframes(rows, emb, ratio=ratio, count=count)]


def similarity_to_m0(
    env: Env, frames: dict[str, list[Any]], ids: Sequence[str], m0: Sequence[str]
) -> dict[str, float]:
    """SemCom's similarity of each UAV's sampled captions to M0's memory."""
    sample = {u: [f.caption for f in evenly_spaced(frames[u], 25)] for u in ids}
    mem_caps = [f.caption for u in m0 for f in evenly_spaced(frames[u], 200)]
    return semcom_similarity(env.encoder.encode, sample, mem_caps)


def as_dicts(qs: Sequence[Any]) -> list[dict[str, Any]]:
    """Simulator questions as the plain dicts ``qa_accuracy`` scores."""
    return [
        {
            "id": q.id,
            "type": q.type,
            "question": q.question,
            "expected": q.expected,
            "object_id": q.object_id,
        }
        for q in qs
    ]


def question_sets(sc: Any, question_set: str, seed: int) -> dict[str, list[dict[str, Any]]]:
    """The scene's questions, plus the rescue mission's when the trial scores those."""
    from simulator.classes import RESCUE_LABELS
    from simulator.questions import mission_questions

    sets = {"scene": as_dicts(sc.questions)}
    if question_set == "field":
        sets["field"] = [q for q in sets["scene"] if q["type"] in ("yes_no", "where")]
    if question_set == "rescue":
        sets["rescue"] = as_dicts(mission_questions(sc, RESCUE_LABELS, seed=seed))
    return sets


def make_ask(
    env: Env, db: TrialDb, sets: dict[str, list[dict[str, Any]]], question_set: str
) -> tuple[Callable[..., tuple[float, dict[str, float]]], Callable[..., list[bool]]]:
    """``ask`` and ``verdicts`` of a trial, sharing one cache of ``/ask`` results."""
    from services.db.session import session_scope
    from services.qa import service as qa
    from services.qa.schemas import AskRequest

    cache: dict[tuple[Any, ...], tuple[float, dict[str, float], list[bool]]] = {}

    def verdicts(uav_ids: Sequence[str], qset: str | None = None) -> list[bool]:
        """Per-question correctness of M0 ∪ ``uav_ids`` (in question order)."""
        ask(uav_ids, qset)
        return cache[(qset or question_set, *sorted(set(uav_ids)))][2]

    def ask(uav_ids: Sequence[str], qset: str | None = None) -> tuple[float, dict[str, float]]:
        name = qset or question_set
        if name not in sets:
            raise ValueError(f"this trial has no {name!r} question set (has {sorted(sets)})")
        questions = sets[name]
        key = tuple(sorted(set(uav_ids)))
        if (name, *key) not in cache:
            if not key:
                acc, per, ok = qa_accuracy(questions, lambda q: {})
            else:

                def one(q: dict[str, Any]) -> dict[str, Any]:
                    with session_scope(db.engine) as s:
                        r = qa.ask(
                            s,
                            store=db.store,
                            embedder=env.encoder,
                            settings=db.settings,
                            request=AskRequest(question=q["question"], uav_ids=list(key)),
                        )
                        return r.model_dump()

                acc, per, ok = qa_accuracy(questions, one)
            cache[(name, *key)] = (acc, per, ok)
        return cache[(name, *key)][0], cache[(name, *key)][1]

    return ask, verdicts


def make_reexam(
    exam_with: Callable[..., dict[str, Any]], questions_per_uav: int
) -> Callable[..., dict[str, Any]]:
    """``Trial.reexam``: each call a new pilot round on the same trial."""
    rounds = [1]

    def reexam(
        *,
        count: int | None = None,
        ratio: float | None = None,
        sampling: str | None = None,
        questions: int | None = None,
    ) -> dict[str, Any]:
        """Another exam on this trial (new pilot round, same M0): scores, qoms, pilot_bits,
        eta, exam_records, to compare pilot plans on one ingestion."""
        rounds.append(rounds[-1] + 1)
        return exam_with(
            round_id=rounds[-1],
            count=count,
            ratio=ratio,
            sampling=sampling,
            questions=questions or questions_per_uav,
        )

    return reexam
