"""Request/response models of `/allocate`, `/allocate/power` and `/allocate/region` (pydantic v2).

The same models serve the HTTP API and `laqa allocate --json`, so both print the same JSON.
Structural checks (types, signs, NaN) live here; checks that need the whole instance (square
gains, K matching, deadline vs pilot time, duplicate ids, K cap) are in `service.py` and the
`Instance` constructor, all reported as 422 with the field named.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from services.allocation.options import AnyOptions, NoOptions, SolverOptions
from services.errors import InvalidInput
from services.types import ShortText, Text

Finite = Annotated[float, Field(allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]

# Physical ranges (docs/allocation.md, "Input ranges"): finite, and far enough inside the float
# range that no product a solver forms (gain × power, bits / rate) can overflow.
MAX_GAIN = 1e6
"""Linear power gain: a real link is below 1; arrays add at most ~10⁶ (60 dB)."""
MAX_CHANNEL_COMPONENT = 1e3
MAX_BANDWIDTH_HZ = 1e12
MAX_DEADLINE_S = 1e7
MAX_POWER_W = 1e3
MAX_NOISE_W = 1.0
MIN_NOISE_W = 1e-30
MAX_BITS = 1e18
MAX_VALUE = 1e6
"""Bound on qom, eta, gae_score, |similarity| (scores and weights, not physical units)."""
MAX_COVERAGE_M2 = 1e12

Gain = Annotated[float, Field(ge=0, le=MAX_GAIN, allow_inf_nan=False)]
Component = Annotated[
    float, Field(ge=-MAX_CHANNEL_COMPONENT, le=MAX_CHANNEL_COMPONENT, allow_inf_nan=False)
]
Value = Annotated[float, Field(ge=0, le=MAX_VALUE, allow_inf_nan=False)]
Bits = Annotated[float, Field(ge=0, le=MAX_BITS, allow_inf_nan=False)]
Power = Annotated[float, Field(gt=0, le=MAX_POWER_W, allow_inf_nan=False)]
Seconds = Annotated[float, Field(ge=0, le=MAX_DEADLINE_S, allow_inf_nan=False)]

EXAMPLE_REQUEST: dict[str, Any] = {
    "uavs": [
        {"id": "uav-01", "qom": 0.6, "eta": 0.1, "payload_bits": 1.68e9, "pilot_bits": 1.6e7},
        {"id": "uav-02", "qom": 0.8, "eta": 0.3, "payload_bits": 1.68e9, "pilot_bits": 1.6e7},
    ],
    "channel": {"gains": [[1e-9, 2e-12], [3e-12, 8e-10]]},
    "bandwidth_hz": 1e7,
    "noise_power_w": 1e-10,
    "deadline_s": 600,
    "pilot_time_s": 2.1,
    "p_max_w": 0.1,
    "p_sum_w": 0.3,
    "solver": "pso",
}


class UavIn(BaseModel):
    """One candidate UAV: its memory value and sizes; optional values some baselines need."""

    model_config = ConfigDict(extra="forbid")

    id: Text = Field(min_length=1, max_length=200, examples=["uav-01"])
    qom: Value = Field(description="Quality of memory from the GAE exam.", examples=[0.6])
    eta: Value = Field(default=1.0, description="Task weight η_k.", examples=[0.1])
    payload_bits: Bits = Field(description="Full candidate memory size S_k.", examples=[1.68e9])
    pilot_bits: Bits = Field(default=0.0, description="Pilot already uploaded, S̃_k.")
    coverage_m2: Annotated[float, Field(ge=0, le=MAX_COVERAGE_M2, allow_inf_nan=False)] | None = (
        Field(default=None, description="Sensed area (SenCen).")
    )
    similarity: Annotated[float, Field(ge=-MAX_VALUE, le=MAX_VALUE, allow_inf_nan=False)] | None = (
        Field(
            default=None,
            description="Similarity to the existing memory (SemCom ranks ascending).",
        )
    )
    gae_score: Value | None = Field(default=None, description="Raw GAE score (Greedy).")


class ComplexVector(BaseModel):
    model_config = ConfigDict(extra="forbid")

    real: list[Component] = Field(max_length=4096)
    imag: list[Component] = Field(max_length=4096)

    @model_validator(mode="after")
    def _same_length(self) -> ComplexVector:
        if len(self.real) != len(self.imag) or not self.real:
            raise ValueError("real and imag must be non-empty and of equal length")
        return self


class ChannelIn(BaseModel):
    """Either effective gains (K×K, gains[k][j] = I_kj, diagonal H_k) or channel vectors."""

    model_config = ConfigDict(extra="forbid")

    gains: list[list[Gain]] | None = Field(
        default=None, description=f"K×K effective gains, each in [0, {MAX_GAIN:g}] (linear)."
    )
    vectors: list[ComplexVector] | None = Field(
        default=None, description="One complex channel vector per UAV (N antennas each)."
    )
    receiver: Literal["mrc", "irc"] = "mrc"

    @model_validator(mode="after")
    def _one_form(self) -> ChannelIn:
        if (self.gains is None) == (self.vectors is None):
            raise ValueError("give exactly one of 'gains' or 'vectors'")
        if self.gains is not None:
            k = len(self.gains)
            if any(len(row) != k for row in self.gains):
                raise ValueError(f"gains must be a square K×K matrix ({k} rows)")
        if self.vectors is not None and len({len(v.real) for v in self.vectors}) > 1:
            raise ValueError("all channel vectors must have the same length N")
        return self


MAX_PLANNED_SNAPSHOTS = 3600
"""An hour of 1-s snapshots: the longest planned channel one request may carry."""


class PlannedChannel(BaseModel):
    """The channel the planned trajectories predict over the upload window (paper §V-D).

    One effective-gain matrix per snapshot, snapshot s holding from ``times_s[s]`` to the next
    (the last to the deadline). Times count from the start of the upload window, the end of
    the pilot phase. MemCen's set is replayed on it before the flight and only a set whose
    every upload finishes is kept (``services.allocation.planned``).
    """

    model_config = ConfigDict(extra="forbid")

    times_s: list[Seconds] = Field(
        min_length=1,
        max_length=MAX_PLANNED_SNAPSHOTS,
        description="Snapshot start times, strictly increasing, from the end of the pilots.",
        examples=[[0.0, 1.0, 2.0]],
    )
    gains: list[list[list[Gain]]] = Field(
        description="S × K × K predicted effective gains (same layout as channel.gains)."
    )
    margin: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = Field(
        default=0.05, description="Payload padding for the fading the prediction leaves out."
    )
    backoff_db: Annotated[float, Field(ge=0, le=30, allow_inf_nan=False)] = Field(
        default=0.0,
        description=(
            "Replay the check on every predicted gain this many dB weaker (the pacing stays "
            "on the prediction): for a forecast with an error of a few dB, which a payload "
            "margin of a few per cent does not cover."
        ),
    )
    policy: Literal["eager", "jit"] = Field(
        default="eager",
        description="Fast-timescale rule replayed: eager spends the leftover budget, jit not.",
    )
    pacing: Literal["planned", "flat"] = Field(
        default="planned",
        description=(
            "How the replayed fast timescale spreads each remaining payload: planned asks for "
            "more while a link is better than what the plan holds ahead of it (its pacing "
            "horizon), flat for an even share of the time left."
        ),
    )
    fill: bool = Field(
        default=True,
        description=(
            "After the search, add UAVs without value (η·QoM = 0), highest η first, while "
            "every upload still finishes: the objective is indifferent to them, the questions "
            "are not (an exam of a few pilot frames can miss what a UAV holds)."
        ),
    )
    search: Literal["repair", "exact"] = Field(
        default="exact",
        description=(
            "repair: trim the solver's set until it finishes, then add back what fits; "
            "exact: the most valuable set that finishes, over up to 14 UAVs with value and "
            "4096 replays of the window (else the repair stands; the report says which)."
        ),
    )

    @model_validator(mode="after")
    def _shapes(self) -> PlannedChannel:
        if len(self.gains) != len(self.times_s):
            raise ValueError(
                f"gains has {len(self.gains)} snapshots for {len(self.times_s)} times_s"
            )
        if any(b <= a for a, b in zip(self.times_s, self.times_s[1:], strict=False)):
            raise ValueError("times_s must be strictly increasing")
        return self


def _first_non_finite(value: Any, path: str) -> str | None:
    if isinstance(value, float) and not math.isfinite(value):
        return path
    if isinstance(value, dict):
        for key, item in value.items():
            found = _first_non_finite(item, f"{path}.{key}" if path else str(key))
            if found:
                return found
    if isinstance(value, list):
        for i, item in enumerate(value):
            found = _first_non_finite(item, f"{path}[{i}]")
            if found:
                return found
    return None


def _typed_options(data: Any) -> Any:
    """Validate ``options`` with the model of the solver the request names: a 422 naming
    ``options.<name>`` (or ``solver`` when the name is unknown)."""
    if not isinstance(data, dict):
        return data
    from services.allocation.solvers import get_solver, parse_options

    solver = data.get("solver", "auto")
    if not isinstance(solver, str):
        return data  # the field's own type check answers
    get_solver(solver)
    raw = data.get("options")
    if raw is not None and not isinstance(raw, (dict, SolverOptions)):
        raise InvalidInput("options: must be an object", details={"field": "options"})
    return {**data, "options": parse_options(solver, raw)}


class AllocateRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [EXAMPLE_REQUEST]})

    @model_validator(mode="before")
    @classmethod
    def _no_nan(cls, data: Any) -> Any:
        """Reject NaN/inf up front with the path named.

        Raised as InvalidInput, not ValueError, on purpose: pydantic would copy the NaN into
        the error body, which JSON cannot carry; an AppError passes through validation and is
        rendered by the one error handler as a 422 naming the field.
        """
        found = _first_non_finite(data, "")
        if found:
            raise InvalidInput(f"{found}: must be finite (no NaN/inf)", details={"field": found})
        return _typed_options(data)

    uavs: list[UavIn]
    channel: ChannelIn
    bandwidth_hz: Annotated[float, Field(gt=0, le=MAX_BANDWIDTH_HZ, allow_inf_nan=False)]
    noise_power_w: Annotated[float, Field(ge=MIN_NOISE_W, le=MAX_NOISE_W, allow_inf_nan=False)] = (
        Field(description="Receiver noise σ² (W).")
    )
    deadline_s: Annotated[float, Field(gt=0, le=MAX_DEADLINE_S, allow_inf_nan=False)]
    pilot_time_s: Seconds | None = Field(
        default=None, description="T_Pilot; computed by eq. (pilot-overhead) when absent."
    )
    p_max_w: Power
    p_sum_w: Power
    solver: Text = Field(
        default="auto",
        max_length=32,
        examples=["auto", "pso", "exact", "waterfilling", "comcen"],
        description="A name from GET /allocate/solvers; auto (default) is certified at any K.",
    )
    mu: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] | None = Field(
        default=None, description="When set, solve problem Q: max μΨ̄ + (1−μ)R̄."
    )
    options: AnyOptions = Field(
        default_factory=NoOptions,
        description=(
            "Options of the named solver (its model below; unknown or mistyped names are a "
            "422 naming options.<name>), e.g. {'beta': 0.5} for pso."
        ),
    )
    time_limit_s: Annotated[float, Field(gt=0, le=600, allow_inf_nan=False)] | None = Field(
        default=None, description="auto: wall-clock budget of the search (default 1 s)."
    )
    gap_tolerance: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] | None = Field(
        default=None,
        description="auto: stop once (bound − objective) / bound is at most this (0.001).",
    )
    planned: PlannedChannel | None = Field(
        default=None,
        description=(
            "Predicted per-snapshot gains over the upload window: MemCen's set (solvers auto, "
            "pso, exact, l2m, l2m_set, dqn, relax_round, waterfilling, tradeoff) is checked on it "
            "and trimmed to what finishes by the deadline; `channel` then holds the statistics."
        ),
    )


MAX_HORIZONS = 10_000
"""At most one pacing horizon per UAV of the largest allowed request."""


class PowerRequest(AllocateRequest):
    """Two-timescale re-allocation: the selected set is fixed, the channel is new."""

    # its own example: the inherited /allocate one lacks the required ``selected``
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [{**EXAMPLE_REQUEST, "selected": ["uav-01", "uav-02"], "mode": "min"}]
        }
    )

    selected: list[ShortText] = Field(
        max_length=MAX_HORIZONS, description="UAV ids whose uploads must complete."
    )
    mode: Literal["min", "max", "eager"] = Field(
        default="min",
        description=(
            "min: minimal powers; max: sum-rate-maximising powers; eager: the minimal powers "
            "scaled by one common factor until P_sum or a P_max binds (every SINR rises, "
            "uploads run ahead while the link is good)."
        ),
    )
    horizon_s: (
        dict[str, Annotated[float, Field(ge=1e-3, le=MAX_DEADLINE_S, allow_inf_nan=False)]] | None
    ) = Field(
        default=None,
        max_length=MAX_HORIZONS,
        description=(
            "Pacing, per selected UAV: the seconds of link as good as the present one that "
            "the rest of the window holds on the planned channel, at least a millisecond. Its "
            "rate target becomes remaining bits / horizon instead of / the time left (rounds "
            "send it when their pacing is planned)."
        ),
        examples=[{"uav-01": 42.0}],
    )


class RegionRequest(AllocateRequest):
    model_config = ConfigDict(
        json_schema_extra={"examples": [{**EXAMPLE_REQUEST, "mus": [0.0, 0.25, 0.5, 0.75, 1.0]}]}
    )

    mus: list[Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]] | None = Field(
        default=None, max_length=101, description="μ values (default 0, 0.1, …, 1)."
    )


class CertificateOut(BaseModel):
    """How far from optimal a MemCen decision may be: an upper bound on P1's optimum."""

    upper_bound: float = Field(description="No feasible set is worth more (Σ η·QoM).")
    objective: float
    gap: float = Field(description="(upper_bound − objective) / upper_bound, 0 when optimal.")
    bound: str = Field(description="Which bound: the optimum itself, or the knapsack relaxation.")
    stopped_by: str | None = Field(
        default=None,
        description="auto: optimal | gap_tolerance | time_limit | local_optimum.",
    )


class AllocateResponse(BaseModel):
    """The decision, per UAV id, plus totals and solver diagnostics."""

    selected: list[str]
    x: dict[str, float]
    power_w: dict[str, float]
    sinr: dict[str, float]
    rate_bps: dict[str, float]
    objective: float = Field(description="Σ η·QoM over the selected UAVs.")
    delivered_objective: float = Field(description="Σ η·QoM over the UAVs that complete.")
    sum_rate_bps: float
    min_rate_bps: float = Field(description="Smallest rate among the selected UAVs (0 if none).")
    upload_time_s: dict[str, float | None] = Field(
        description="Per selected UAV: T_Pilot + remaining payload / rate (None if rate is 0)."
    )
    feasible: bool
    delivered: list[str] = Field(description="UAVs whose rate completes their upload.")
    pilot_time_s: float
    solver: str
    solve_time_s: float
    warnings: list[str] = Field(default_factory=list)
    certificate: CertificateOut | None = Field(
        default=None, description="Bound and gap (MemCen's solvers; None for the baselines)."
    )
    fallback: str | None = Field(
        default=None,
        description="The solver that answered instead (water-filling past its regime: auto).",
    )
    diagnostics: dict[str, Any] = Field(default_factory=dict)


class RegionPoint(BaseModel):
    mu: float
    selected: list[str]
    objective: float
    sum_rate_bps: float
    psi_bar: float
    rate_bar: float
    q_value: float


class RegionResponse(BaseModel):
    points: list[RegionPoint]
    solve_time_s: float


class SolverInfo(BaseModel):
    """One registered solver (``GET /allocate/solvers``)."""

    name: str
    summary: str
    capabilities: dict[str, Any] = Field(
        description="max_k, max_candidates, channel_forms, supports_mu, learned, certified, "
        "objective."
    )
    options: dict[str, Any] = Field(description="JSON schema of the solver's options.")


class SolverList(BaseModel):
    solvers: list[str] = Field(description="Names, sorted.")
    catalog: list[SolverInfo]
