"""Query priors η_k (eq. question-prior) and the exam budget split L_k ≈ L·η_k.

Three sources: the data-size prior (no task prior: η_k ∝ |D_k| or S_k under identical sampling
density), a semantic belief map B(i, j) over a grid, integrated over the cells each route
observes and normalised (§V-D), or weights given by the caller. All functions are pure.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from services.errors import InvalidInput


def normalise(weights: Mapping[str, float], *, field: str = "eta_prior") -> dict[str, float]:
    """Finite, non-negative weights scaled to sum 1 (uniform when all are zero)."""
    if not weights:
        raise InvalidInput(f"{field} is empty", details={"field": field})
    vals = np.array([float(v) for v in weights.values()], dtype=np.float64)
    if not np.all(np.isfinite(vals)) or np.any(vals < 0):
        raise InvalidInput(f"{field} must be finite and >= 0", details={"field": field})
    total = float(vals.sum())
    if total <= 0:
        return {k: 1.0 / len(weights) for k in weights}
    return {k: float(v) / total for k, v in zip(weights, vals, strict=True)}


def data_size_prior(sizes: Mapping[str, float]) -> dict[str, float]:
    """η_k ∝ size of D_k (frame count or bits): the default when the mission gives no prior."""
    return normalise(sizes, field="data_size")


def route_cells(
    xy_m: np.ndarray,
    *,
    extent_m: tuple[float, float, float, float],
    shape: tuple[int, int],
    footprint_m: float = 0.0,
) -> np.ndarray:
    """Boolean mask (ny, nx) of the grid cells Ω_k observed along a route.

    Parameters
    ----------
    xy_m : (n, 2) positions in metres.
    extent_m : (x_min, x_max, y_min, y_max) of the grid.
    shape : (ny, nx) cells.
    footprint_m : camera footprint radius; cells whose centre lies within it of a pose count.
    """
    xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
    x0, x1, y0, y1 = extent_m
    ny, nx = shape
    mask = np.zeros((ny, nx), dtype=bool)
    if len(xy) == 0:
        return mask
    cx = x0 + (np.arange(nx) + 0.5) * (x1 - x0) / nx
    cy = y0 + (np.arange(ny) + 0.5) * (y1 - y0) / ny
    if footprint_m > 0:
        gx, gy = np.meshgrid(cx, cy)
        for px, py in xy:
            mask |= (gx - px) ** 2 + (gy - py) ** 2 <= footprint_m**2
    ix = np.clip(((xy[:, 0] - x0) / (x1 - x0) * nx).astype(int), 0, nx - 1)
    iy = np.clip(((xy[:, 1] - y0) / (y1 - y0) * ny).astype(int), 0, ny - 1)
    mask[iy, ix] = True
    return mask


def belief_map_prior(
    routes_xy_m: Mapping[str, np.ndarray],
    belief: np.ndarray,
    *,
    extent_m: tuple[float, float, float, float],
    footprint_m: float = 0.0,
) -> dict[str, float]:
    """η_k ∝ Σ_{(i,j) ∈ Ω_k} B(i, j), normalised over the candidates.

    ``belief`` has shape (ny, nx), rows along y; it must be finite and non-negative.
    """
    b = np.asarray(belief, dtype=np.float64)
    if b.ndim != 2 or not np.all(np.isfinite(b)) or np.any(b < 0):
        raise InvalidInput("belief map must be a finite, non-negative 2-D grid")
    mass = {}
    for uav, xy in routes_xy_m.items():
        cells = route_cells(xy, extent_m=extent_m, shape=b.shape, footprint_m=footprint_m)
        mass[uav] = float(b[cells].sum())
    return normalise(mass, field="belief_map")


def footprint_points(boxes_m: np.ndarray, *, spacing_m: float = 4.0) -> np.ndarray:
    """Points along each building's footprint outline, for the belief maps below.

    The maps measure "distance to the nearest building"; measured to building *centres*, a
    street in a dense core of 40-m blocks looks as open as a suburban lawn (both ~20 m from a
    centre). Sampling the outlines makes it the distance to the nearest wall. ``boxes_m`` is
    (n, ≥4) with columns x_min, y_min, x_max, y_max; returns (m, 2).
    """
    b = np.atleast_2d(np.asarray(boxes_m, dtype=np.float64))
    if b.size == 0:
        return np.zeros((0, 2))
    if b.ndim != 2 or b.shape[1] < 4 or not np.all(np.isfinite(b[:, :4])) or spacing_m <= 0:
        raise InvalidInput("building boxes must be finite (x_min, y_min, x_max, y_max) rows")
    out = []
    for x0, y0, x1, y1 in b[:, :4]:
        nx = max(int(np.ceil(abs(x1 - x0) / spacing_m)), 1)
        ny = max(int(np.ceil(abs(y1 - y0) / spacing_m)), 1)
        xs = np.linspace(x0, x1, nx + 1)
        ys = np.linspace(y0, y1, ny + 1)
        out += [
            np.column_stack([xs, np.full_like(xs, y0)]),
            np.column_stack([xs, np.full_like(xs, y1)]),
        ]
        out += [
            np.column_stack([np.full_like(ys, x0), ys]),
            np.column_stack([np.full_like(ys, x1), ys]),
        ]
    return np.unique(np.concatenate(out), axis=0)


def rescue_belief_map(
    buildings_xy_m: np.ndarray,
    *,
    extent_m: tuple[float, float, float, float],
    shape: tuple[int, int],
) -> np.ndarray:
    """Suburban-rescue belief B_res: distance to the nearest building, normalised to [0, 1].

    Open ground far from buildings is where a person in need is likeliest to be seen (§V-D).
    Returns shape (ny, nx).
    """
    pts = np.asarray(buildings_xy_m, dtype=np.float64).reshape(-1, 2)
    x0, x1, y0, y1 = extent_m
    ny, nx = shape
    cx = x0 + (np.arange(nx) + 0.5) * (x1 - x0) / nx
    cy = y0 + (np.arange(ny) + 0.5) * (y1 - y0) / ny
    gx, gy = np.meshgrid(cx, cy)
    if len(pts) == 0:
        return np.ones((ny, nx))
    d = np.min(np.hypot(gx[..., None] - pts[:, 0], gy[..., None] - pts[:, 1]), axis=-1)
    top = float(d.max())
    return d / top if top > 0 else np.zeros_like(d)


def inspection_belief_map(
    buildings_xy_m: np.ndarray,
    *,
    extent_m: tuple[float, float, float, float],
    shape: tuple[int, int],
) -> np.ndarray:
    """Urban-inspection belief B_ins = 1 − B_res: mass concentrates on the built-up area."""
    return 1.0 - rescue_belief_map(buildings_xy_m, extent_m=extent_m, shape=shape)


def split_budget(total: int, eta: Mapping[str, float], *, minimum: int = 1) -> dict[str, int]:
    """L_k ≈ L·η_k by largest remainders, each at least ``minimum``, summing to ``total``.

    ``total`` must be at least ``minimum·K`` so every candidate sits a non-empty exam.
    """
    k = len(eta)
    if total < minimum * k:
        raise InvalidInput(
            f"total_questions={total} is below {minimum} per UAV for {k} UAVs",
            details={"field": "total_questions"},
        )
    w = normalise(eta)
    raw = {u: total * w[u] for u in w}
    out = {u: int(np.floor(r)) for u, r in raw.items()}
    left = total - sum(out.values())
    for u in sorted(w, key=lambda u: (-(raw[u] - np.floor(raw[u])), u))[:left]:
        out[u] += 1
    # lift starved candidates to the minimum, taking from the largest shares
    for u in sorted(w, key=lambda u: (raw[u], u)):
        while out[u] < minimum:
            donor = max(out, key=lambda v: (out[v] - raw[v], out[v], v))
            if out[donor] <= minimum:
                donor = max(out, key=lambda v: (out[v], v))
            out[donor] -= 1
            out[u] += 1
    return out


def given_prior(eta: Mapping[str, float], uav_ids: Sequence[str]) -> dict[str, float]:
    """Validate a per-request prior: one weight for exactly the candidate UAVs."""
    missing = [u for u in uav_ids if u not in eta]
    extra = [u for u in eta if u not in uav_ids]
    if missing or extra:
        raise InvalidInput(
            "eta_prior must give one weight per candidate UAV",
            details={"field": "eta_prior", "missing": missing, "unexpected": extra},
        )
    return normalise({u: eta[u] for u in uav_ids})
