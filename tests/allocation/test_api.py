"""`/allocate`, `/allocate/power`, `/allocate/region` over real HTTP: contract and validation."""

from __future__ import annotations

import copy

import httpx
import numpy as np
import pytest

from services.allocation.schemas import EXAMPLE_REQUEST
from tests.allocation.helpers import small_instance


def request_from_instance(inst, solver: str = "pso") -> dict:
    return {
        "uavs": [
            {
                "id": inst.ids[i],
                "qom": float(inst.qom[i]),
                "eta": float(inst.eta[i]),
                "payload_bits": float(inst.payload_bits[i]),
                "pilot_bits": float(inst.pilot_bits[i]),
                "coverage_m2": float(inst.coverage_m2[i]),
                "similarity": float(inst.similarity[i]),
                "gae_score": float(inst.gae_score[i]),
            }
            for i in range(inst.k)
        ],
        "channel": {"gains": inst.gains.tolist()},
        "bandwidth_hz": inst.bandwidth_hz,
        "noise_power_w": inst.noise_power_w,
        "deadline_s": inst.deadline_s,
        "p_max_w": inst.p_max_w,
        "p_sum_w": inst.p_sum_w,
        "solver": solver,
    }


RESPONSE_FIELDS = {
    "selected",
    "x",
    "power_w",
    "sinr",
    "rate_bps",
    "objective",
    "sum_rate_bps",
    "min_rate_bps",
    "upload_time_s",
    "feasible",
    "solve_time_s",
    "diagnostics",
    "delivered",
}


def test_example_request_gives_the_contract(allocation_url: str) -> None:
    r = httpx.post(allocation_url + "/allocate", json=EXAMPLE_REQUEST, timeout=30)
    assert r.status_code == 200, r.text
    body = r.json()
    assert set(body) >= RESPONSE_FIELDS
    assert body["feasible"] is True
    assert set(body["x"]) == {"uav-01", "uav-02"}
    for uid in body["selected"]:
        assert body["upload_time_s"][uid] <= EXAMPLE_REQUEST["deadline_s"]
    assert body["objective"] == pytest.approx(
        sum(u["qom"] * u["eta"] for u in EXAMPLE_REQUEST["uavs"] if u["id"] in body["selected"])
    )
    assert {"iterations", "zero_one_residual", "trace"} <= set(body["diagnostics"])


@pytest.mark.parametrize(
    "solver",
    ["pso", "exact", "waterfilling", "comcen", "sencen", "faircen", "greedy", "semcom", "remember"],
)
def test_every_solver_answers_with_the_same_fields(allocation_url: str, solver: str) -> None:
    req = request_from_instance(small_instance(6, seed=4), solver)
    body = httpx.post(allocation_url + "/allocate", json=req, timeout=60).json()
    assert set(body) >= RESPONSE_FIELDS, body
    assert body["solver"] == solver
    assert sum(body["power_w"].values()) <= req["p_sum_w"] * (1 + 1e-9)


def test_channel_vectors_with_irc(allocation_url: str) -> None:
    rng = np.random.default_rng(0)
    h = (rng.standard_normal((3, 8)) + 1j * rng.standard_normal((3, 8))) * 1e-5
    req = copy.deepcopy(EXAMPLE_REQUEST)
    req["uavs"].append({"id": "uav-03", "qom": 0.5, "eta": 0.5, "payload_bits": 1e9})
    req["channel"] = {
        "vectors": [{"real": v.real.tolist(), "imag": v.imag.tolist()} for v in h],
        "receiver": "irc",
    }
    body = httpx.post(allocation_url + "/allocate", json=req, timeout=30).json()
    assert body["feasible"] is True and len(body["x"]) == 3


def bad(**patch) -> dict:
    req = copy.deepcopy(EXAMPLE_REQUEST)
    for key, value in patch.items():
        if key == "gains":
            req["channel"]["gains"] = value
        else:
            req[key] = value
    return req


@pytest.mark.parametrize(
    ("req", "field"),
    [
        (bad(gains=[[1e-9, 2e-12]]), "gains"),
        (bad(gains=[[1e-9, -2e-12], [3e-12, 8e-10]]), "gains"),
        (bad(gains=[[1e-9, 2e-12, 1.0], [3e-12, 8e-10, 1.0], [1, 1, 1]]), "channel.gains"),
        (bad(bandwidth_hz=0), "bandwidth_hz"),
        (bad(p_sum_w=0), "p_sum_w"),
        (bad(p_max_w=-0.1), "p_max_w"),
        (bad(deadline_s=2.0), "deadline_s"),
        (bad(solver="nope"), "solver"),
        (bad(uavs=[EXAMPLE_REQUEST["uavs"][0]] * 2), "uavs[].id"),
        (bad(options={"beta": -1}), "beta"),
    ],
)
def test_bad_input_is_422_naming_the_field(allocation_url: str, req: dict, field: str) -> None:
    r = httpx.post(allocation_url + "/allocate", json=req, timeout=30)
    assert r.status_code == 422, r.text
    assert field in r.json()["error"]["message"]


def test_nan_gain_is_422(allocation_url: str) -> None:
    raw = httpx.Request("POST", "/", json=EXAMPLE_REQUEST).content.decode().replace("1e-09", "NaN")
    r = httpx.post(
        allocation_url + "/allocate",
        content=raw.replace('"gains":[[1e-9', '"gains":[[NaN'),
        headers={"content-type": "application/json"},
        timeout=30,
    )
    assert r.status_code == 422
    assert "gains" in r.json()["error"]["message"]


def test_k_above_the_cap_is_422(allocation_url: str, monkeypatch: pytest.MonkeyPatch) -> None:
    from services.config import get_settings

    monkeypatch.setenv("LAQA_MAX_UAVS", "1")
    get_settings.cache_clear()
    try:
        r = httpx.post(allocation_url + "/allocate", json=EXAMPLE_REQUEST, timeout=30)
    finally:
        monkeypatch.delenv("LAQA_MAX_UAVS")
        get_settings.cache_clear()
    assert r.status_code == 422 and "uavs" in r.json()["error"]["message"]


def test_nothing_fits_is_empty_and_feasible(allocation_url: str) -> None:
    req = bad(p_max_w=1e-12, p_sum_w=1e-12, solver="exact")
    body = httpx.post(allocation_url + "/allocate", json=req, timeout=30).json()
    assert body["selected"] == [] and body["feasible"] is True


def test_power_mode_keeps_the_set_under_a_new_channel(allocation_url: str) -> None:
    inst = small_instance(8, seed=2)
    first = httpx.post(
        allocation_url + "/allocate", json=request_from_instance(inst, "exact"), timeout=30
    ).json()
    new = small_instance(8, seed=2)  # same UAVs; new fading below
    rng = np.random.default_rng(9)
    req = request_from_instance(new)
    req["channel"]["gains"] = (new.gains * rng.uniform(0.8, 1.25, new.gains.shape)).tolist()
    req["selected"] = first["selected"]
    for mode in ("min", "max"):
        req["mode"] = mode
        body = httpx.post(allocation_url + "/allocate/power", json=req, timeout=60).json()
        assert body["selected"] == first["selected"]
        if body["feasible"]:
            assert set(body["delivered"]) >= set(first["selected"])
        else:
            assert body["diagnostics"]["dropped"]
    req["selected"] = ["uav-99"]
    r = httpx.post(allocation_url + "/allocate/power", json=req, timeout=30)
    assert r.status_code == 422 and "selected" in r.json()["error"]["message"]


def test_region_sweep_spans_both_endpoints(allocation_url: str) -> None:
    req = request_from_instance(small_instance(8, seed=5, p_sum_w=0.1))
    req["mus"] = [0.0, 0.5, 1.0]
    body = httpx.post(allocation_url + "/allocate/region", json=req, timeout=120).json()
    pts = body["points"]
    assert [p["mu"] for p in pts] == [0.0, 0.5, 1.0]
    assert pts[2]["objective"] >= max(p["objective"] for p in pts) - 1e-12
    assert pts[0]["sum_rate_bps"] >= max(p["sum_rate_bps"] for p in pts) - 1e-6
    assert pts[2]["psi_bar"] == pytest.approx(1.0)


@pytest.mark.parametrize("path", ["/allocate", "/allocate/region"])
def test_an_empty_fleet_is_an_empty_decision_not_a_500(allocation_url: str, path: str) -> None:
    """Found by the schemathesis fuzzer: /allocate/region divided by the max of no weights."""
    req = {**copy.deepcopy(EXAMPLE_REQUEST), "uavs": [], "channel": {"gains": []}}
    r = httpx.post(allocation_url + path, json=req, timeout=30)
    assert r.status_code == 200, r.text
    body = r.json()
    selections = [p["selected"] for p in body["points"]] if "points" in body else [body["selected"]]
    assert selections and all(s == [] for s in selections)
