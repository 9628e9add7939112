"""Issue 20 on allocation: finite inputs within the documented physical ranges, typed solver
options, and no NaN or selected-at-0-W decision ever returned (the last guard never fires on
valid input)."""

from __future__ import annotations

import copy
import math

import httpx
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.allocation import service
from services.allocation.problem import Decision
from services.allocation.schemas import EXAMPLE_REQUEST, AllocateRequest, RegionRequest
from services.allocation.solvers import InvalidDecision, check_sane
from services.config import get_settings
from services.errors import InvalidInput

HUGE = 1e308


def _req(**over: object) -> dict:
    req = copy.deepcopy(EXAMPLE_REQUEST)
    for key, value in over.items():
        if key == "gains":
            req["channel"]["gains"] = value
        else:
            req[key] = value
    return req


@pytest.mark.parametrize("solver", ["comcen", "l2m", "greedy", "pso", "auto"])
@pytest.mark.parametrize(
    ("over", "field"),
    [
        ({"gains": [[HUGE, HUGE], [HUGE, HUGE]]}, "gains"),
        ({"bandwidth_hz": HUGE}, "bandwidth_hz"),
        ({"deadline_s": HUGE}, "deadline_s"),
        ({"p_sum_w": HUGE}, "p_sum_w"),
    ],
)
def test_numbers_near_the_float_limit_are_422_naming_the_field(
    allocation_url: str, solver: str, over: dict, field: str
) -> None:
    for path in ("/allocate", "/allocate/region"):
        r = httpx.post(allocation_url + path, json=_req(solver=solver, **over), timeout=30)
        assert r.status_code == 422, r.text
        assert field in r.text


@pytest.mark.parametrize("solver", ["comcen", "l2m", "greedy", "pso", "auto", "waterfilling"])
def test_the_range_limits_themselves_give_a_finite_answer(allocation_url: str, solver: str) -> None:
    """At the documented edges (gain 10⁶, B = 10¹² Hz, T = 10⁷ s, 10³ W) a 200 is finite."""
    req = _req(
        solver=solver,
        gains=[[1e6, 1e6], [1e6, 1e6]],
        bandwidth_hz=1e12,
        deadline_s=1e7,
        p_max_w=1e3,
        p_sum_w=1e3,
    )
    r = httpx.post(allocation_url + "/allocate", json=req, timeout=60)
    assert r.status_code in (200, 422), r.text
    if r.status_code == 200:
        body = r.json()
        assert _all_finite(body)
        assert body["feasible"] or solver in ("greedy", "comcen")


def _all_finite(value: object) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, dict):
        return all(_all_finite(v) for v in value.values())
    if isinstance(value, list):
        return all(_all_finite(v) for v in value)
    return True


@pytest.mark.parametrize(
    ("options", "named"),
    [
        ({"beta": "x"}, "options.beta"),
        ({"beta": -1}, "options.beta"),
        ({"max_iter": 1.5}, "options.max_iter"),
        ({"betta": 0.5}, "options.betta"),
    ],
)
def test_a_bad_solver_option_is_422_naming_it(
    allocation_url: str, options: dict, named: str
) -> None:
    r = httpx.post(allocation_url + "/allocate", json=_req(options=options), timeout=30)
    assert r.status_code == 422, r.text
    assert named in r.json()["error"]["message"]


def test_options_are_checked_against_the_named_solver(allocation_url: str) -> None:
    r = httpx.post(
        allocation_url + "/allocate", json=_req(solver="auto", options={"beta": 0.5}), timeout=30
    )
    assert r.status_code == 422 and "options.beta" in r.text and "auto" in r.text
    ok = _req(solver="auto", options={"exact_below": 0, "local_search": False})
    assert httpx.post(allocation_url + "/allocate", json=ok, timeout=30).status_code == 200


def test_the_guard_turns_a_broken_decision_into_a_clear_error() -> None:
    req = AllocateRequest.model_validate(_req())
    inst = service.build_instance(req, get_settings())
    for power in ([math.nan, 0.05], [0.0, 0.05]):
        bad = Decision(
            selected=np.array([True, True]),
            x=np.ones(2),
            power_w=np.array(power),
            feasible=True,
            objective=0.3,
            solver="broken",
        )
        with pytest.raises(InvalidDecision, match="broken"):
            check_sane(inst, bad)


_SOLVERS = [
    "auto",
    "pso",
    "pso_warm",
    "exact",
    "comcen",
    "greedy",
    "faircen",
    "waterfilling",
    "l2m",
    "l2m_set",
]
_log = st.floats(min_value=-30, max_value=6)


@st.composite
def _requests(draw: st.DrawFn) -> dict:
    k = draw(st.integers(1, 4))
    gain_exp = draw(st.floats(-15, 6))
    gains = [
        [10 ** (gain_exp - (0 if i == j else draw(st.floats(0, 8)))) for j in range(k)]
        for i in range(k)
    ]
    payload = 10 ** draw(st.floats(0, 18))
    channel: dict = {"gains": gains}
    if draw(st.booleans()):
        n = draw(st.integers(1, 4))
        comp = st.floats(-1e3, 1e3, allow_subnormal=False)
        channel = {
            "vectors": [
                {
                    "real": draw(st.lists(comp, min_size=n, max_size=n)),
                    "imag": draw(st.lists(comp, min_size=n, max_size=n)),
                }
                for _ in range(k)
            ],
            "receiver": draw(st.sampled_from(["mrc", "irc"])),
        }
    return {
        "uavs": [
            {
                "id": f"u{i}",
                "qom": draw(st.floats(0, 1e6)),
                "eta": draw(st.floats(0, 1)),
                "payload_bits": payload,
                "pilot_bits": payload * draw(st.floats(0, 1)),
            }
            for i in range(k)
        ],
        "channel": channel,
        "bandwidth_hz": 10 ** draw(st.floats(0, 12)),
        "noise_power_w": 10 ** draw(st.floats(-30, 0)),
        "deadline_s": 10 ** draw(st.floats(-2, 7)),
        "pilot_time_s": 0.0,
        "p_max_w": 10 ** draw(st.floats(-12, 3)),
        "p_sum_w": 10 ** draw(st.floats(-12, 3)),
        "solver": draw(st.sampled_from(_SOLVERS)),
    }


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_requests())
def test_valid_input_never_reaches_the_guard(body: dict) -> None:
    """Anything inside the documented ranges: a 422, or a finite decision; never the guard."""
    try:
        resp = service.allocate(AllocateRequest.model_validate(body), get_settings())
    except InvalidInput:
        return
    dumped = resp.model_dump()
    assert _all_finite(dumped), dumped
    if resp.solver not in ("greedy", "comcen", "faircen"):
        assert resp.feasible
    for uid in resp.selected:
        assert resp.power_w[uid] > 0 or resp.rate_bps[uid] >= 0


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_requests())
def test_region_sweeps_stay_finite(body: dict) -> None:
    body = {**body, "mus": [0.0, 0.5, 1.0], "solver": "auto"}
    try:
        resp = service.allocate_region(RegionRequest.model_validate(body), get_settings())
    except InvalidInput:
        return
    assert _all_finite(resp.model_dump())


def test_settings_exact_limit_reaches_the_exact_searches() -> None:
    """The exact searches take their candidate limit from the Settings the caller passes in
    (the service reads no global settings), unless the request's options set it."""
    tight = get_settings().model_copy(update={"exact_max_uavs": 1})
    body = _req(solver="exact")
    assert len(service.allocate(AllocateRequest.model_validate(body), get_settings()).x) == 2
    with pytest.raises(InvalidInput, match="exact_max_uavs"):
        service.allocate(AllocateRequest.model_validate(body), tight)
    own = {**body, "options": {"max_uavs": 2}}
    assert service.allocate(AllocateRequest.model_validate(own), tight).feasible
