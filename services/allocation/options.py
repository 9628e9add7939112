"""Typed options of every solver (pydantic; strict types, unknown names refused).

One light module (pydantic only) so the request model can show every solver's options in
OpenAPI without importing the solvers; each solver class names its model as ``Options``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

EXACT_MAX_UAVS = 24
"""Default for the exact searches' candidate limit (``Settings.exact_max_uavs`` overrides it:
the service fills ``max_uavs`` / ``exact_max_uavs`` from the settings it is given)."""


class SolverOptions(BaseModel):
    """Base of every solver's options: strict types, unknown names refused."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class NoOptions(SolverOptions):
    """This solver takes no options."""


class AutoOptions(SolverOptions):
    """Options of ``auto`` (the request's ``time_limit_s`` and ``gap_tolerance`` fill them)."""

    time_limit_s: float = Field(
        default=1.0, gt=0, le=600, description="Wall-clock budget of the search (s)."
    )
    gap_tolerance: float = Field(
        default=1e-3,
        ge=0,
        le=1,
        description="Stop once (bound − objective) / bound is at most this.",
    )
    exact_below: int = Field(
        default=32,
        ge=0,
        le=64,
        description="Prove optimality by branch-and-bound (seeded, time-limited) when at most "
        "this many UAVs have value; 0: never.",
    )
    coupling_bound: bool = Field(
        default=True,
        description="When greedy misses the knapsack bound: solve the SINR-coupling cone "
        "relaxation (a tighter bound) and also try a greedy admitting by its fractional x.",
    )
    multi_start: bool = Field(
        default=True,
        description="Also start from greedy by value alone and keep the better start.",
    )
    local_search: bool = Field(default=True, description="Drop-and-refill moves after greedy.")
    pso_polish: bool = Field(
        default=False, description="Also run the paper's PSO (K ≤ 300) and keep the better set."
    )


class SenCenOptions(SolverOptions):
    """Options of ``sencen``."""

    max_uavs: int | None = Field(
        default=None,
        ge=1,
        le=64,
        description="Most UAVs with coverage enumerated exactly "
        "(default: settings.exact_max_uavs).",
    )


class ExactOptions(SolverOptions):
    """Options of ``exact``."""

    max_uavs: int | None = Field(
        default=None,
        ge=1,
        le=64,
        description="Most UAVs with value it enumerates (default: settings.exact_max_uavs).",
    )


class PsoOptions(SolverOptions):
    """Options of ``pso`` (the paper's penalty successive optimisation, Table II)."""

    beta: float = Field(default=0.5, gt=0, le=1e6, allow_inf_nan=False, description="Penalty β.")
    max_iter: int = Field(default=50, ge=1, le=1000, description="Most surrogate solves.")
    tol: float = Field(default=1e-7, gt=0, le=1, description="Stop when max |Δx|, |Δq| < tol.")
    x0: float = Field(default=0.5, ge=0, le=1, description="Start value of every x_k.")
    drop_below: float = Field(
        default=1e-4, ge=0, lt=1, description="x below this leaves the active set."
    )
    polish: bool = Field(default=True, description="1-for-1 swaps after rounding.")
    fill: bool = Field(default=True, description="Zero-weight UAVs on the leftover budget.")


class RelaxRoundOptions(SolverOptions):
    """Options of ``relax_round``."""

    iterations: int = Field(default=1, ge=1, le=100, description="Surrogate solves (paper: 1).")
    x0: float = Field(default=0.5, ge=0, le=1, description="Start value of every x_k.")


class TradeoffOptions(SolverOptions):
    """Options of ``tradeoff`` (problem Q)."""

    mu: float | None = Field(
        default=None, ge=0, le=1, description="μ of problem Q (default the request's, else 0.5)."
    )
    exact_max_uavs: int | None = Field(
        default=None,
        ge=1,
        le=64,
        description="Endpoint A is exact up to this many candidates, else PSO "
        "(default: settings.exact_max_uavs).",
    )


class WaterfillingOptions(SolverOptions):
    """Options of ``waterfilling``."""

    strict_closed_form: bool = Field(
        default=False,
        description=(
            "Keep the closed form (repaired exactly) even where the noise-limited assumption "
            "fails; by default such an instance is solved by 'auto' instead (the response "
            "says so)."
        ),
    )


class L2MOptions(SolverOptions):
    """Options of ``l2m``."""

    decoder: Literal["best", "expected", "proba"] = Field(
        default="best",
        description="Admission order: best of both, expected gain p·w, or probability (paper).",
    )


class SetL2MOptions(SolverOptions):
    """Options of ``l2m_set``."""

    decoder: Literal["ensemble", "refine", "best", "expected", "proba"] = Field(
        default="ensemble",
        description="Admission order(s): 'best' of p·w and p orders; 'refine' also re-walks "
        "that order without each member it admitted (drop-one and refill); 'ensemble' refines "
        "both network orders and the classic w/p⁰ and w orders, and keeps the best.",
    )
    refine_members: int = Field(
        default=16,
        ge=0,
        le=64,
        description="How many first-admitted members 'refine' and 'ensemble' drop.",
    )
    refine_passes: int = Field(
        default=3, ge=1, le=16, description="Rounds of drop-one and refill (each from the last)."
    )


class PsoWarmOptions(SolverOptions):
    """Options of ``pso_warm`` (PSO warm-started from auto)."""

    beta: float = Field(
        default=0.5, gt=0, le=1e6, allow_inf_nan=False, description="Penalty β (× max weight)."
    )
    max_iter: int = Field(default=30, ge=1, le=1000, description="Most surrogate solves.")
    outsiders: float = Field(
        default=1.0, ge=0, le=10, description="Outsiders in the active set, × auto's set size."
    )
    max_active: int = Field(
        default=200,
        ge=1,
        le=2000,
        description="Largest active set (the cone program's size; its cost grows fast).",
    )
    time_limit_s: float = Field(
        default=1.0, gt=0, le=600, description="Time budget of the auto start (s)."
    )
    pso_time_limit_s: float = Field(
        default=2.5,
        gt=0,
        le=600,
        description="Time budget of the PSO iterations (s); they stop at time_limit_s + this "
        "after the start, so an auto start that overran leaves them less.",
    )
    warm_exact_below: int = Field(
        default=32,
        ge=0,
        le=64,
        description="The auto start's exact_below (0: the start is greedy + local search only).",
    )


AnyOptions = (
    AutoOptions
    | PsoWarmOptions
    | PsoOptions
    | ExactOptions
    | WaterfillingOptions
    | RelaxRoundOptions
    | L2MOptions
    | SetL2MOptions
    | SenCenOptions
    | TradeoffOptions
    | NoOptions
)
"""Every solver's options model: the request's ``options`` is one of them (per ``solver``)."""
