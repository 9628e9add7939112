"""A client that got a 201 must be able to read what it created (found while generating clients).

``api/deps.py``'s ``get_session`` commits in the exit code of a yield dependency, which FastAPI
(0.118 and later) runs *after* the response is sent: the 201 of ``POST /uavs`` can reach the
client before its row is committed, and the client's next call (``GET /uavs/{id}``, a frame
upload) gets a 404. On an idle machine the commit usually wins the race; under load or on a
busy PostgreSQL it does not (a UAV registered by the generated client was "unknown" to the
batch upload right after it). The test makes the race certain by slowing every commit of the
server (the apps run in this process) by 0.3 s. Fix (shared code): ``SessionDep`` with
``Depends(get_session, scope="function")``, as ``api/qa.py`` already does for its own routes.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from sqlalchemy.orm import Session


@pytest.fixture
def slow_commits(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    original = Session.commit

    def commit(self: Session) -> None:
        time.sleep(0.3)
        original(self)

    monkeypatch.setattr(Session, "commit", commit)
    yield


def test_a_registered_uav_is_readable_as_soon_as_its_201_arrives(
    stack: Any, slow_commits: None
) -> None:
    url = stack.services["ingestion"].url
    uav = "uav-ryw-" + uuid.uuid4().hex[:6]
    with httpx.Client(base_url=url, timeout=30) as c:
        assert c.post("/uavs", json={"id": uav}).status_code == 201
        r = c.get(f"/uavs/{uav}")
    assert r.status_code == 200, r.text


def test_the_qa_service_already_commits_before_answering(stack: Any, slow_commits: None) -> None:
    """The counter-example that shows the fix works: ``/ask`` commits before its response."""
    url = stack.services["qa"].url
    with httpx.Client(base_url=url, timeout=60) as c:
        r = c.post("/ask", json={"question": "Is there a fire truck?"})
        assert r.status_code == 200, r.text
        assert c.get(f"/ask/{r.json()['id']}").status_code == 200
