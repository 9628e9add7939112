"""`/allocate` with a planned channel (two time scales): MemCen's set is checked on it.

Real HTTP to the allocation service. The instance is the contract example: two UAVs whose
statistics let both finish easily; the planned channel blocks uav-02 after 100 s, so its
upload cannot finish by the deadline and the check must take it out of the set.
"""

from __future__ import annotations

import copy

import httpx
import numpy as np
import pytest

from services.allocation.schemas import EXAMPLE_REQUEST, MAX_PLANNED_SNAPSHOTS

TIMES = [0.0, 100.0, 200.0, 300.0, 400.0, 500.0]


def planned(block_after_s: float | None = 100.0) -> dict:
    """uav-02's gain drops 60 dB from ``block_after_s`` on (None: never)."""
    base = np.array(EXAMPLE_REQUEST["channel"]["gains"], dtype=float)
    snaps = []
    for t in TIMES:
        g = base.copy()
        if block_after_s is not None and t >= block_after_s:
            g[:, 1] *= 1e-6  # its column: own gain and the interference it causes
        snaps.append(g.tolist())
    return {"times_s": TIMES, "gains": snaps}


def post(url: str, body: dict, path: str = "/allocate") -> httpx.Response:
    return httpx.post(url + path, json=body, timeout=60)


def test_statistics_alone_select_both(allocation_url: str) -> None:
    r = post(allocation_url, EXAMPLE_REQUEST)
    assert r.status_code == 200, r.text
    assert sorted(r.json()["selected"]) == ["uav-01", "uav-02"]
    assert "planned_check" not in r.json()["diagnostics"]


def test_the_planned_check_drops_the_upload_that_would_miss_the_deadline(
    allocation_url: str,
) -> None:
    r = post(allocation_url, {**EXAMPLE_REQUEST, "planned": planned()})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["selected"] == ["uav-01"]
    check = body["diagnostics"]["planned_check"]
    assert sorted(check["selected_on_statistics"]) == ["uav-01", "uav-02"]
    assert check["dropped"] == ["uav-02"] and check["added"] == []
    assert check["finishes_on_planned"] == ["uav-01"]
    assert check["planned_left_bits"]["uav-01"] == pytest.approx(0.0, abs=1.0)
    # the kept set gets powers that deliver it on the request's statistics
    assert body["feasible"] and body["delivered"] == ["uav-01"]
    assert body["power_w"]["uav-02"] == 0.0 and body["power_w"]["uav-01"] > 0


def test_a_planned_channel_that_stays_good_changes_nothing(allocation_url: str) -> None:
    r = post(allocation_url, {**EXAMPLE_REQUEST, "planned": planned(None)})
    assert r.status_code == 200, r.text
    check = r.json()["diagnostics"]["planned_check"]
    assert sorted(r.json()["selected"]) == ["uav-01", "uav-02"]
    assert check["dropped"] == [] and sorted(check["finishes_on_planned"]) == [
        "uav-01",
        "uav-02",
    ]


def test_a_late_blockage_spares_an_upload_that_finishes_before_it(allocation_url: str) -> None:
    # blocked only from 500 s on: at ~10 Mbit/s alone it has sent 1.68 Gbit well before
    r = post(allocation_url, {**EXAMPLE_REQUEST, "planned": planned(500.0)})
    assert r.status_code == 200, r.text
    assert sorted(r.json()["selected"]) == ["uav-01", "uav-02"]


def test_a_backoff_checks_the_set_on_a_weaker_forecast(allocation_url: str) -> None:
    # both finish on the forecast as given; 30 dB weaker, the pair no longer does
    plain = post(allocation_url, {**EXAMPLE_REQUEST, "planned": planned(None)}).json()
    weak = post(allocation_url, {**EXAMPLE_REQUEST, "planned": {**planned(None), "backoff_db": 30}})
    assert weak.status_code == 200, weak.text
    check = weak.json()["diagnostics"]["planned_check"]
    assert plain["diagnostics"]["planned_check"]["backoff_db"] == 0.0
    assert check["backoff_db"] == 30.0
    assert sorted(plain["selected"]) == ["uav-01", "uav-02"]
    assert len(weak.json()["selected"]) < 2 and check["dropped"]


def test_snapshots_after_the_deadline_are_not_replayed(allocation_url: str) -> None:
    # a plan that outlasts the upload window: the last snapshot starts after T − T_Pilot
    body = {**EXAMPLE_REQUEST, "planned": planned()}
    body["planned"]["times_s"] = [0.0, 100.0, 200.0, 300.0, 400.0, 700.0]
    r = post(allocation_url, body)
    assert r.status_code == 200, r.text
    check = r.json()["diagnostics"]["planned_check"]
    assert check["snapshots"] == 6 and check["snapshots_in_window"] == 5


def _bad(**planned_fields: object) -> dict:
    body = copy.deepcopy({**EXAMPLE_REQUEST, "planned": planned()})
    body["planned"].update(planned_fields)
    return body


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        (_bad(times_s=TIMES[:-1]), "snapshots"),
        (_bad(times_s=[0.0, 100.0, 100.0, 300.0, 400.0, 500.0]), "strictly increasing"),
        (_bad(gains=[[[1e-9, 0, 0]] * 3] * 6), "planned.gains"),
        (_bad(gains=[[[1e-9, -1.0], [0.0, 1e-9]]] * 6), "greater than or equal"),
        (_bad(margin=2.0), "margin"),
        (_bad(backoff_db=-1.0), "backoff_db"),
        (_bad(policy="later"), "policy"),
        (_bad(times_s=[float(t) for t in range(MAX_PLANNED_SNAPSHOTS + 1)]), "times_s"),
        ({**_bad(), "solver": "comcen"}, "baseline"),
    ],
)
def test_bad_planned_channels_are_422(allocation_url: str, body: dict, needle: str) -> None:
    r = post(allocation_url, body)
    assert r.status_code == 422, r.text
    assert needle in r.text


def test_non_finite_planned_gains_are_422(allocation_url: str) -> None:
    raw = httpx.Request("POST", "/", json={**EXAMPLE_REQUEST, "planned": planned()})
    text = raw.content.decode().replace('"gains":[[[1e-09', '"gains":[[[Infinity', 1)
    assert "Infinity" in text
    r = httpx.post(
        allocation_url + "/allocate",
        content=text,
        headers={"content-type": "application/json"},
        timeout=30,
    )
    assert r.status_code == 422, r.text
    assert "planned" in r.json()["error"]["message"]


@pytest.mark.parametrize("path", ["/allocate/power", "/allocate/region"])
def test_only_allocate_takes_a_planned_channel(allocation_url: str, path: str) -> None:
    body = {**EXAMPLE_REQUEST, "planned": planned(), "selected": ["uav-01"]}
    if path.endswith("region"):
        body.pop("selected")
    r = post(allocation_url, body, path)
    assert r.status_code == 422, r.text
    assert "planned" in r.json()["error"]["message"]


def test_planned_pacing_keeps_an_upload_that_front_loads_before_its_blockage(
    allocation_url: str,
) -> None:
    # blocked from 300 s on, minimal powers: spread evenly over the window uav-02 has sent
    # half its payload by then; paced by the plan it sends it all before the blockage
    out = {}
    for pacing in ("flat", "planned"):
        plan = {**planned(300.0), "policy": "jit", "pacing": pacing}
        r = post(allocation_url, {**EXAMPLE_REQUEST, "planned": plan})
        assert r.status_code == 200, r.text
        out[pacing] = r.json()
        assert out[pacing]["diagnostics"]["planned_check"]["pacing"] == pacing
    assert out["flat"]["selected"] == ["uav-01"]
    assert sorted(out["planned"]["selected"]) == ["uav-01", "uav-02"]
    r = post(allocation_url, {**EXAMPLE_REQUEST, "planned": {**planned(), "pacing": "late"}})
    assert r.status_code == 422 and "pacing" in r.text


def _with_a_zero_value_uav() -> tuple[dict, list]:
    """The example plus uav-03 at QoM 0 on a steady link like uav-01's."""
    body = copy.deepcopy(EXAMPLE_REQUEST)
    body["uavs"].append(
        {"id": "uav-03", "qom": 0.0, "eta": 0.5, "payload_bits": 1.68e9, "pilot_bits": 1.6e7}
    )
    g = np.array(body["channel"]["gains"])
    g3 = np.full((3, 3), g[0, 1])
    g3[:2, :2] = g
    g3[2, 2] = g[0, 0]
    body["channel"]["gains"] = g3.tolist()
    return {**body, "solver": "exact"}, [g3.tolist()] * len(TIMES)


def test_the_fill_adds_uploads_without_value_while_everyone_still_finishes(
    allocation_url: str,
) -> None:
    # the exact solver's set has no zero-value member; the capacity it leaves carries uav-03
    body, steady = _with_a_zero_value_uav()
    got = {}
    for fill in (True, False):
        plan = {"times_s": TIMES, "gains": steady, "fill": fill}
        r = post(allocation_url, {**body, "planned": plan})
        assert r.status_code == 200, r.text
        got[fill] = r.json()
    assert sorted(got[False]["selected"]) == ["uav-01", "uav-02"]
    assert sorted(got[True]["selected"]) == ["uav-01", "uav-02", "uav-03"]
    check = got[True]["diagnostics"]["planned_check"]
    assert check["filled"] == ["uav-03"] and check["added"] == []
    assert sorted(check["finishes_on_planned"]) == ["uav-01", "uav-02", "uav-03"]
    assert got[True]["objective"] == pytest.approx(got[False]["objective"])
