"""Does MemCen's Town05 set finish in flight? Its pre-flight check against the forecast error.

Allocation only, no ingestion and no exam (seconds per seed): the trial's scenario, η (rescue
belief), pilots as the fleet picks them, and as QoM a ground-truth proxy (the share of the
scene's objects a UAV saw that no M0 UAV saw; for development only, no solver reads it in a
real trial). For each variant ``margin:backoff_db:forecast_sigma_db`` it runs MemCen's two
timescales (``benchmarks.town05.two_timescale``) and prints, per seed, the delivered
Σ η·QoM-proxy, the completed uploads and the uploads lost in flight.

    python -m benchmarks.town05_backoff --seeds 100-109 --variants 0.05:0:3,0.05:1.5:3

Development seeds only: the confirmatory blocks (``prereg.md``) are refused.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np

from benchmarks.e2e import Trial
from benchmarks.stats import CONFIRM_SEEDS
from benchmarks.town05 import two_timescale
from benchmarks.trial_steps import eta_of, simulate_fleet
from services.config import get_settings
from services.orchestrator.fleet import choose_pilots


def proxy_trial(seed: int) -> Trial:
    """A Town05 trial without memory: channels, η, pilots and a ground-truth QoM proxy."""
    st = get_settings()
    sc, frames, ids, m0 = simulate_fleet(
        "town05",
        seed,
        n_uavs=10,
        frames_per_uav=None,
        platform_caps=None,
        m0_size=3,
        perception="vlm",
    )
    payload = {u: float(sum(f.payload_bits for f in frames[u])) for u in ids}
    eta = eta_of(sc, frames, ids, payload, "rescue")
    pilot_bits = {}
    for u in ids:
        p = choose_pilots(
            frames[u],
            uav_id=u,
            round_id=1,
            count=None,
            ratio=st.gae_pilot_ratio,
            sampling=st.gae_pilot_sampling,
        )
        pilot_bits[u] = float(sum(f.payload_bits for f in p))
    seen = [set(o.seen_by) for o in sc.objects if o.seen_by]
    known = set(m0)
    qom = {
        u: 0.0
        if u in known
        else sum(1 for s in seen if u in s and not s & known) / max(len(seen), 1)
        for u in ids
    }
    ch = sc.channels
    return Trial(
        preset="town05",
        seed=seed,
        scenario=sc,
        ids=ids,
        m0=m0,
        scores=qom,
        qoms=qom,
        eta=eta,
        payload_bits=payload,
        pilot_bits=pilot_bits,
        coverage_m2={u.id: float(u.coverage_m2) for u in sc.uavs},
        similarity=dict.fromkeys(ids, 0.0),
        h=np.asarray(ch.h)[[ch.uav_ids.index(u) for u in ids]],
        questions=[],
        ask=lambda *_a, **_k: (0.0, {}),
        close=lambda: None,
    )


def run_variant(trial: Trial, margin: float, backoff_db: float, sigma_db: float) -> dict[str, Any]:
    """MemCen's set under one check variant: delivered value, completed and lost uploads."""
    details: list[dict[str, Any]] = []
    two_timescale(
        trial,
        methods=[("MemCen", "pso")],
        with_qa=False,
        margin=margin,
        details=details,
        forecast_sigma_db=sigma_db,
        backoff_db=backoff_db,
    )
    d = details[0]
    value = {u: trial.eta[u] * trial.qoms[u] for u in trial.ids}
    return {
        "value": float(sum(value[u] for u in d["complete"])),
        "completed": len(d["complete"]),
        "lost": [u for u in d["slow_set"] if u not in d["complete"]],
    }


def _seeds(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="100-109", help="a range LO-HI (development seeds)")
    p.add_argument("--variants", default="0.05:0:3,0.05:1.5:3,0.05:3:3")
    a = p.parse_args()
    seeds = _seeds(a.seeds)
    if set(seeds) & set(CONFIRM_SEEDS):
        raise SystemExit("confirmatory seeds (benchmarks/prereg.md): development only here")
    variants = [tuple(float(x) for x in v.split(":")) for v in a.variants.split(",")]
    totals: dict[str, list[float]] = {}
    for seed in seeds:
        trial = proxy_trial(seed)
        row = {f"{m:g}:{b:g}:{s:g}": run_variant(trial, m, b, s) for m, b, s in variants}
        print(json.dumps({"seed": seed, **row}), flush=True)
        for k, r in row.items():
            t = totals.setdefault(k, [0.0, 0.0, 0.0])
            t[0] += r["value"]
            t[1] += r["completed"]
            t[2] += len(r["lost"])
    for k, (v, c, lost) in totals.items():
        print(f"{k}: value {v:.4f}, completed {c:.0f}, lost in flight {lost:.0f}, n = {len(seeds)}")


if __name__ == "__main__":
    main()
