"""The campus trial that Table VII, Fig. 14 and Fig. 15 share (paper §VI, ``campus`` preset).

One place for what the three benches repeat: the run's configuration and seed-block check,
the pre-registered trial (three panoramic UAVs, M0 one UAV, L_k = 5 from 10 % random pilots,
presence and where questions), the shared Milvus + embedder, the per-seed loop that rewrites
the outputs after every seed, and the header line every output starts with.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from benchmarks.e2e import Env, Trial, run_trial
from benchmarks.prereg import SeedBlockRefused, git_commit
from benchmarks.stats import CONFIRM_SEEDS

Say = Callable[[str], None]
Writer = Callable[[Path, list[dict[str, Any]], "CampusConfig", dict[str, float]], dict[str, Any]]

CAMPUS_SEEDS = range(7200, 7400)
L_K = 5  # §VI: "the physical three-UAV setting with L_k = 5"
PILOT_RATIO = 0.10  # §VI: 10 % random sampling when no onboard key frames


@dataclass
class CampusConfig:
    """One campus run: trials, first seed, flight length, the confirmatory switch."""

    seeds: int = 20
    first_seed: int = 0
    frames: int | None = None  # per UAV; None: the preset's 2,000 (200 s at 10 Hz)
    confirm: bool = False
    perception: str = "vlm"
    candidates: str = "others"  # "others": the UAVs outside M0; "all": M0's UAV too (QoM 0)
    command: str = ""
    git_commit: str = ""

    @property
    def seed_list(self) -> list[int]:
        return list(range(self.first_seed, self.first_seed + self.seeds))


def check_campus_seeds(seeds: Iterable[int], confirm: bool) -> None:
    """Refuse the pre-registered blocks (7000–7099, 7200–7399) unless ``confirm``."""
    hit = sorted(set(seeds) & (set(CONFIRM_SEEDS) | set(CAMPUS_SEEDS)))
    if hit and not confirm:
        raise SeedBlockRefused(
            f"seeds {hit[0]}–{hit[-1]} belong to a pre-registered confirmatory block "
            "(7000–7099, campus 7200–7399; benchmarks/prereg.md); development runs may not use "
            "them. Pass --confirm for the confirmatory run."
        )


@contextmanager
def campus_trial(
    env: Env, seed: int, config: CampusConfig, *, m0: Sequence[str] | None = None, say: Say
) -> Iterator[Trial]:
    """A campus trial under the pre-registered protocol, closed on exit; M0 drawn unless given."""
    trial = run_trial(
        env,
        preset="campus",
        seed=seed,
        n_uavs=3,
        frames_per_uav=config.frames,
        m0_size=1,
        m0=m0,
        questions_per_uav=L_K,
        pilot_ratio=PILOT_RATIO,
        pilot_sampling="random",
        question_set="field",
        perception=config.perception,
        progress=say,
    )
    try:
        yield trial
    finally:
        trial.close()


def candidates_of(trial: Trial, which: str = "others") -> Trial:
    """The trial restricted to the UAVs outside M0 (``"others"``), or all of them (``"all"``:
    as the paper's Fig. 14, which lists QoM 0 for the UAV whose memory is M0)."""
    if which == "all":
        return trial
    return replace(trial, ids=[u for u in trial.ids if u not in trial.m0])


def env_run(
    out_dir: Path,
    config: CampusConfig,
    body: Callable[[Env], Any],
    say: Say,
    *,
    embedding_model: str | None = None,
) -> tuple[Any, dict[str, float]]:
    """Start the shared Milvus + embedder (the product's unless ``embedding_model``), run
    ``body``, stop; returns (result, timings)."""
    check_campus_seeds(config.seed_list, config.confirm)
    config.git_commit = git_commit()
    out_dir.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="campus-bench-"))
    timings = {"load_avg_1min_start": os.getloadavg()[0]}
    t0 = time.perf_counter()
    env = Env.start(work, embedding_model=embedding_model)
    timings["stack_start_s"] = time.perf_counter() - t0
    try:
        res = body(env)
    finally:
        env.stop()
        shutil.rmtree(work, ignore_errors=True)
    timings["total_s"] = time.perf_counter() - t0
    timings["captions_embedded"] = float(env.encoder.stats["encoded"])
    timings["caption_lookups"] = float(env.encoder.stats["texts"])
    timings["embedding_s"] = env.encoder.stats["encode_s"]
    timings["load_avg_1min_end"] = os.getloadavg()[0]
    say(f"campus bench done in {timings['total_s'] / 60:.1f} min")
    return res, timings


def run_seeds(
    out_dir: Path,
    config: CampusConfig,
    one_seed: Callable[[Env, int, CampusConfig, Say], dict[str, Any]],
    write: Writer,
    progress: Callable[[int, dict[str, Any], float], str],
    say: Say,
) -> dict[str, Any]:
    """Every seed of ``config`` on one stack; the outputs are rewritten after each seed (a cut
    run keeps what finished) and once more with the run's timings."""
    results: list[dict[str, Any]] = []

    def body(env: Env) -> None:
        for i, seed in enumerate(config.seed_list):
            t0 = time.perf_counter()
            results.append(one_seed(env, seed, config, say))
            say(f"[{i + 1}/{config.seeds}] {progress(seed, results[-1], time.perf_counter() - t0)}")
            write(out_dir, results, config, {})

    _, timings = env_run(out_dir, config, body, say)
    return write(out_dir, results, config, timings)


def header_line(
    config: CampusConfig,
    timings: dict[str, float],
    default_command: str,
    extra: Sequence[str] = (),
    *,
    seeds_note: str = "",
) -> str:
    """``Command: …; commit …; seeds …; frames per UAV …; <extra>; load … → …; total … min.``"""
    last = config.first_seed + config.seeds - 1
    parts = [
        f"Command: `{config.command or default_command}`",
        f"commit {config.git_commit}",
        f"seeds {config.first_seed}–{last}{seeds_note}",
        f"frames per UAV {config.frames or 2000}",
        *extra,
        f"load {timings.get('load_avg_1min_start', float('nan')):.1f} → "
        f"{timings.get('load_avg_1min_end', float('nan')):.1f}",
        f"total {timings.get('total_s', float('nan')) / 60:.1f} min.",
    ]
    return "; ".join(parts)
