"""Fig. 14 of the paper on the ``campus`` preset: QoM / GAE matrices and the redundancy ablation.

Per trial seed each UAV's memory is M0 in turn (three exams on one scenario): (a) every other
UAV's marginal QoM, (b) its GAE score (mean unanswered exam questions). The ablation keeps
M0 = uav-01 with one upload allowed and sets each candidate's QoM beside its trajectory overlap
(share of its frames within 5 m of a uav-01 frame, from the poses) and semantic overlap (share
of its captions whose nearest uav-01 caption has cosine ≥ 0.9 under the product's embedding
model), and the QA accuracy of M0 ∪ {candidate}. Rules: ``benchmarks/prereg.md``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.campus_setup import CampusConfig, Say, campus_trial, header_line, run_seeds
from benchmarks.e2e import Env, Trial
from benchmarks.stats import bootstrap_interval
from benchmarks.town05 import two_timescale

ABLATION_M0 = "uav-01"
UAVS = ("uav-01", "uav-02", "uav-03")
TRAJ_RADIUS_M = 5.0
SEMANTIC_THRESHOLD = 0.9


def trajectory_overlap(
    ref_xy: np.ndarray, xy: np.ndarray, radius_m: float = TRAJ_RADIUS_M
) -> float:
    """Share of the positions ``xy`` (n, 2) within ``radius_m`` of some position in ``ref_xy``."""
    from scipy.spatial import cKDTree

    if len(xy) == 0 or len(ref_xy) == 0:
        return 0.0
    d, _ = cKDTree(np.asarray(ref_xy, float)).query(np.asarray(xy, float), k=1)
    return float(np.mean(d <= radius_m))


def semantic_overlap(
    ref_vecs: np.ndarray, vecs: np.ndarray, threshold: float = SEMANTIC_THRESHOLD
) -> float:
    """Share of the rows of ``vecs`` whose highest cosine similarity to ``ref_vecs`` ≥ threshold."""
    if len(vecs) == 0 or len(ref_vecs) == 0:
        return 0.0
    a = np.asarray(ref_vecs, float)
    b = np.asarray(vecs, float)
    a = a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-12)
    b = b / np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-12)
    best = np.max(b @ a.T, axis=1)
    return float(np.mean(best >= threshold))


def overlaps(encoder: Any, scenario: Any) -> dict[str, dict[str, dict[str, float]]]:
    """Trajectory and semantic overlap of every UAV j with every other UAV i: ``[kind][i][j]``."""
    ids = [u.id for u in scenario.uavs]
    frames = {u: scenario.frames_of(u) for u in ids}
    xy = {u: np.array([f.pose[:2] for f in frames[u]], float) for u in ids}
    vec = {u: encoder.encode([f.caption or "" for f in frames[u]]) for u in ids}
    out: dict[str, dict[str, dict[str, float]]] = {"trajectory": {}, "semantic": {}}
    for i in ids:
        out["trajectory"][i] = {j: trajectory_overlap(xy[i], xy[j]) for j in ids if j != i}
        out["semantic"][i] = {j: semantic_overlap(vec[i], vec[j]) for j in ids if j != i}
    return out


def ablation(trial: Trial, over: dict[str, dict[str, dict[str, float]]]) -> dict[str, Any]:
    """One upload beside M0: each candidate's QoM, overlaps, whether it fits, QA accuracy."""
    m0 = list(trial.m0)
    rows = []
    for u in [x for x in trial.ids if x not in m0]:
        (r,) = two_timescale(replace(trial, ids=[u]), methods=(("MemCen", "pso"),), with_qa=False)
        rows.append(
            {
                "uav": u,
                "qom": trial.qoms[u],
                "score": trial.scores[u],
                "fits": bool(r.selected),
                "trajectory_overlap": over["trajectory"][m0[0]][u],
                "semantic_overlap": over["semantic"][m0[0]][u],
                "accuracy": trial.ask(m0 + [u])[0],
            }
        )
    fitting = [r for r in rows if r["fits"]]
    pick = max(fitting, key=lambda r: r["qom"])["uav"] if fitting else None
    return {"m0_accuracy": trial.ask(m0)[0], "n_questions": len(trial.questions), "rows": rows,
            "pick": pick}  # fmt: skip


def fig14_seed(env: Env, seed: int, config: CampusConfig, say: Say) -> dict[str, Any]:
    """Three exams on one scenario (each UAV as M0) and the ablation with M0 = uav-01."""
    out: dict[str, Any] = {"seed": seed, "qom": {}, "score": {}}
    for m0 in UAVS:
        with campus_trial(env, seed, config, m0=[m0], say=say) as trial:
            cands = [u for u in trial.ids if u != m0]
            out["qom"][m0] = {u: trial.qoms[u] for u in cands}
            out["score"][m0] = {u: trial.scores[u] for u in cands}
            if m0 == ABLATION_M0:
                out["overlap"] = overlaps(env.encoder, trial.scenario)
                out["ablation"] = ablation(trial, out["overlap"])
    return out


def run_fig14(out_dir: Path, config: CampusConfig, *, say: Say = print) -> dict[str, Any]:
    """Fig. 14 over ``config.seeds`` scenarios; writes ``fig14.md`` / ``.json`` / ``.png``."""

    def progress(seed: int, run: dict[str, Any], _s: float) -> str:
        return f"fig14 seed {seed}: pick {run['ablation']['pick']}"

    return run_seeds(out_dir, config, fig14_seed, _write, progress, say)


def _matrix(runs: Sequence[dict[str, Any]], key: str) -> list[list[Any]]:
    """Mean [interval] (n) of ``key`` for M0 (rows) × candidate (columns); None on the diagonal."""
    return [
        [None if i == j else bootstrap_interval([r[key][i][j] for r in runs]) for j in UAVS]
        for i in UAVS
    ]


def fig14_md(
    runs: Sequence[dict[str, Any]], config: CampusConfig, timings: dict[str, float]
) -> str:
    """The matrices, the overlaps and the ablation as Markdown (every cell with n)."""
    n = len(runs)
    lines = [
        "# Fig. 14 (campus, paper §VI)",
        "",
        header_line(config, timings, "laqa bench --figure 14") + f" n = {n} scenarios.",
        "",
    ]
    if not runs:
        return "\n".join(lines)
    for key, title, fmt in (
        ("qom", "(a) marginal QoM (row: M0, column: candidate)", "{:.2f}"),
        ("score", "(b) GAE score: mean unanswered exam questions (L_k = 5)", "{:.2f}"),
    ):
        lines += [f"## {title}", "", "| M0 \\ candidate | " + " | ".join(UAVS) + " |",
                  "|---|" + "---|" * len(UAVS)]  # fmt: skip
        for i, row in zip(UAVS, _matrix(runs, key), strict=True):
            cells = ["–" if c is None else f"{c.num(fmt)}" for c in row]
            lines.append(f"| {i} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += _overlap_md(runs) + _ablation_md(runs)
    return "\n".join(lines)


def _overlap_md(runs: Sequence[dict[str, Any]]) -> list[str]:
    lines = [
        f"## Overlaps the preset produces (trajectory: within {TRAJ_RADIUS_M:.0f} m; semantic: "
        f"cosine ≥ {SEMANTIC_THRESHOLD}), mean [interval] over n = {len(runs)}",
        "",
        "| of UAV j with UAV i | trajectory | semantic |",
        "|---|---|---|",
    ]
    for i in UAVS:
        for j in UAVS:
            if i != j:
                t = bootstrap_interval([r["overlap"]["trajectory"][i][j] for r in runs])
                s = bootstrap_interval([r["overlap"]["semantic"][i][j] for r in runs])
                lines.append(f"| {j} with {i} | {t.pct()} | {s.pct()} |")
    return [*lines, ""]


def _ablation_md(runs: Sequence[dict[str, Any]]) -> list[str]:
    lines = [
        f"## (c) one-upload redundancy ablation, M0 = {ABLATION_M0}",
        "",
        "| seed | candidate | QoM | trajectory overlap | semantic overlap | fits | "
        "accuracy M0 ∪ {k} | M0 alone | MemCen picks |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    lower, better = 0, 0
    for r in runs:
        ab = r["ablation"]
        for row in ab["rows"]:
            lines.append(
                f"| {r['seed']} | {row['uav']} | {row['qom']:.2f} | "
                f"{100 * row['trajectory_overlap']:.1f} % | "
                f"{100 * row['semantic_overlap']:.1f} % | "
                f"{'yes' if row['fits'] else 'no'} | {100 * row['accuracy']:.0f} % | "
                f"{100 * ab['m0_accuracy']:.0f} % | {'✓' if ab['pick'] == row['uav'] else ''} |"
            )
        rows = {x["uav"]: x for x in ab["rows"]}
        if ab["pick"] is not None and len(rows) == 2:
            p = rows[ab["pick"]]
            o = next(x for x in ab["rows"] if x["uav"] != ab["pick"])
            lower += int(p["semantic_overlap"] <= o["semantic_overlap"])
            better += int(p["accuracy"] >= o["accuracy"])
    lines += [
        "",
        f"MemCen's pick has the lower semantic overlap in {lower} of {len(runs)} scenarios and "
        f"answers at least as many questions as the other candidate in {better} of {len(runs)} "
        f"({runs[0]['ablation']['n_questions']} questions each).",
    ]
    return lines


def plot_fig14(runs: Sequence[dict[str, Any]], out: Path) -> Path:
    """(a) QoM matrix, (b) GAE-score matrix (means over n), (c) the ablation of the first seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2), constrained_layout=True)
    n = len(runs)
    for ax, key, title in (
        (axes[0], "qom", "(a) marginal QoM"),
        (axes[1], "score", "(b) GAE score"),
    ):
        m = np.array([[np.nan if c is None else c.mean for c in row] for row in _matrix(runs, key)])
        im = ax.imshow(m, cmap="viridis")
        for (i, j), v in np.ndenumerate(m):
            if np.isfinite(v):
                ax.text(j, i, f"{v:.2f}", ha="center", va="center", color="w")
        ax.set_xticks(range(3), UAVS)
        ax.set_yticks(range(3), [f"M0={u}" for u in UAVS])
        ax.set_title(f"{title} (n = {n})")
        fig.colorbar(im, ax=ax, shrink=0.8)
    ab = runs[0]["ablation"]
    labels = [r["uav"] for r in ab["rows"]]
    x = np.arange(len(labels))
    bars = (
        ("qom", "QoM"),
        ("trajectory_overlap", "traj. overlap"),
        ("semantic_overlap", "sem. overlap"),
        ("accuracy", "QA acc. M0∪{k}"),
    )
    for k, (field, name) in enumerate(bars):
        axes[2].bar(x + 0.2 * k - 0.3, [r[field] for r in ab["rows"]], 0.2, label=name)
    axes[2].axhline(ab["m0_accuracy"], color="k", ls="--", label="QA acc. M0 alone")
    axes[2].set_xticks(x, [f"{u}{' (pick)' if u == ab['pick'] else ''}" for u in labels])
    axes[2].set_title(f"(c) one upload, M0 = {ABLATION_M0}, seed {runs[0]['seed']}")
    axes[2].legend(fontsize=7)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _write(
    out_dir: Path, runs: list[dict[str, Any]], config: CampusConfig, timings: dict[str, float]
) -> dict[str, Any]:
    md = fig14_md(runs, config, timings)
    files = {"fig14_md": str(out_dir / "fig14.md"), "fig14_json": str(out_dir / "fig14.json")}
    (out_dir / "fig14.md").write_text(md + "\n")
    (out_dir / "fig14.json").write_text(
        json.dumps({"config": config.__dict__, "timings": timings, "runs": runs}, indent=1)
    )
    if runs:
        files["fig14_png"] = str(plot_fig14(runs, out_dir / "fig14.png"))
    return {"markdown": md, "files": files, "timings_s": timings}
