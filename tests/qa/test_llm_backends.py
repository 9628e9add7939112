"""The model backends for real: `openai` over HTTP against `transformers serve` (SmolLM2 GGUF),
and `transformers` in-process on the same GGUF. SmolLM2-135M is too weak to answer well; what
must hold is the wiring: tool steps and answers go through schema validation, prose replies end
as invalid steps with a trace (never a 500), evidence is real memory, and a dead server is a 503.
"""

from __future__ import annotations

import httpx
import pytest

from services.memory.retriever import MemoryRetriever
from services.memory.server import free_port
from services.qa.agent import answer_question
from tests.llm.fake_openai import Scripted
from tests.qa.conftest import make_settings, qa_app, serve

VALID_TYPES = {"yes_no", "where", "which", "when", "count", "attribute", "duration", "order",
               "describe", "objects", "text", "unknown"}  # fmt: skip
TOOL_NAMES = {"search_objects", "count_objects", "search_text", "search_position", "search_time"}


def _check_wiring(body: dict, known_ids: set[int]) -> None:
    """The protocol, whatever the model's quality: it was asked (tools API or JSON steps); a
    tool call it made was run and answered, or its invalid step ended in the extractive path."""
    assert body["type"] in VALID_TYPES
    trace = body["trace"]
    asked = [s for s in trace if s.get("step") in ("tool_calls", "memory_step", "memory_answer")]
    assert asked
    ran = [s for s in trace if s.get("tool")]
    fallback = [s for s in trace if s.get("step") == "fallback"]
    assert ran or fallback
    if fallback:
        assert fallback[0]["to"] == "extractive" and fallback[0]["reason"]
    assert {e["memory_id"] for e in body["evidence"]} <= known_ids
    assert set(body["uav_ids"]) <= {"uav-01", "uav-02", "uav-03"}


def _call(name: str, arguments: str, call_id: str = "c1") -> dict:
    return {"id": call_id, "type": "function", "function": {"name": name, "arguments": arguments}}


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_openai_backend_over_real_http(
    tmp_path,
    milvus_server,
    memory,
    sqlite_url,
    transformers_serve,
):
    settings = make_settings(
        tmp_path, milvus_server.uri, memory.prefix, sqlite_url,
        llm_backend="openai", llm_base_url=transformers_serve, llm_model="auto",
        llm_max_attempts=1, llm_timeout_s=600, qa_timeout_s=900,
        # the wiring, not the answer: a short reply budget (one 256-token reply took > 300 s
        # of CPU at load 10; a truncated tool call is an invalid step, which the test accepts)
        qa_llm_max_tokens=48,
    )  # fmt: skip
    with serve(qa_app(settings)) as url:
        r = httpx.post(
            f"{url}/ask", json={"question": "Is there a fire truck?", "max_rounds": 1}, timeout=900
        )
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["backend"] == "openai"
        _check_wiring(body, set(memory.ids))
        assert httpx.get(f"{url}/ask/{body['id']}", timeout=30).json()["trace"] == body["trace"]


def test_openai_backend_down_is_503(tmp_path, milvus_server, memory, sqlite_url):
    settings = make_settings(
        tmp_path, milvus_server.uri, memory.prefix, sqlite_url,
        llm_backend="openai", llm_base_url=f"http://127.0.0.1:{free_port()}/v1",
        llm_model="some-model", llm_timeout_s=5,
    )  # fmt: skip
    with serve(qa_app(settings)) as url:
        r = httpx.post(f"{url}/ask", json={"question": "Is there a bus?"}, timeout=120)
        assert r.status_code == 503, r.text
        assert r.json()["error"]["code"] == "backend_unavailable"
        # the same stack still answers extractively when asked to
        ok = httpx.post(
            f"{url}/ask", json={"question": "Is there a bus?", "backend": "extractive"}, timeout=60
        )
        assert ok.status_code == 200 and ok.json()["yes_no"] is False


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_transformers_backend_local(memory, smollm2_backend):
    retriever = MemoryRetriever(memory.store, memory.embedder)
    before = smollm2_backend.stats.snapshot()
    res = answer_question(
        retriever, "Which drone saw the statue?", backend="transformers", llm=smollm2_backend,
        max_rounds=1, timeout_s=900, llm_max_tokens=48, max_attempts=1,
    )  # fmt: skip
    spent = smollm2_backend.stats.diff(smollm2_backend.stats.snapshot(), before)
    # the agent's budget is each generation's max_new_tokens (the backend default is 512)
    assert spent["calls"] >= 1 and spent["completion_tokens"] <= 48 * spent["calls"]
    body = {**res.as_dict(), "evidence": [e.as_dict() for e in res.evidence]}
    _check_wiring(body, set(memory.ids))
    assert res.backend == "transformers"
    invalid = [s for s in res.trace if "invalid" in s]
    # a 135M model either answers in schema (grounded) or its invalid replies are traced
    assert invalid or any(s.get("step") == "answer" for s in res.trace)


def test_qa_llm_max_tokens_reaches_the_request_body(
    tmp_path, milvus_server, memory, sqlite_url, monkeypatch
):
    """``LAQA_QA_LLM_MAX_TOKENS`` is the budget of every model call of ``/ask``, over HTTP.

    The recording test server of ``tests/llm`` shows the bodies the backend really sent: the
    tool step and the final answer both carry the QA budget, not the backend's default.
    """
    from services.config import get_settings
    from tests.llm.fake_openai import fake_openai

    monkeypatch.setenv("LAQA_QA_LLM_MAX_TOKENS", "77")
    get_settings.cache_clear()
    try:
        with fake_openai() as (llm_url, state):
            state.script = [
                Scripted(tool_calls=[_call("search_text", '{"query": "fire truck"}')],
                         finish_reason="tool_calls"),
                Scripted(tool_calls=[_call("answer", '{"type": "yes_no", "answer": "Yes.", '
                                           '"yes_no": true, "uav_ids": ["uav-01"], '
                                           '"evidence_ids": [1]}', "c2")],
                         finish_reason="tool_calls"),
            ]  # fmt: skip
            settings = make_settings(
                tmp_path, milvus_server.uri, memory.prefix, sqlite_url,
                llm_backend="openai", llm_base_url=llm_url, llm_model="m", llm_max_tokens=500,
            )  # fmt: skip
            assert settings.qa_llm_max_tokens == 77
            with serve(qa_app(settings)) as url:
                r = httpx.post(
                    f"{url}/ask", json={"question": "Is there a fire truck?", "max_rounds": 1},
                    timeout=120,
                )  # fmt: skip
            assert r.status_code == 200, r.text
            body = r.json()
            assert body["backend"] == "openai" and body["yes_no"] is True
            assert [q["max_tokens"] for q in state.requests] == [77, 77]
            # the tools API: every tool offered, the call answered with a tool message
            names = {t["function"]["name"] for t in state.requests[0]["tools"]}
            assert names == TOOL_NAMES | {"answer"}
            sent = state.requests[1]["messages"]
            assert sent[-2]["tool_calls"][0]["function"]["name"] == "search_text"
            assert sent[-1]["role"] == "tool" and sent[-1]["tool_call_id"] == "c1"
            assert body["uav_ids"] == ["uav-01"] and 1 in {e["memory_id"] for e in body["evidence"]}
    finally:
        monkeypatch.delenv("LAQA_QA_LLM_MAX_TOKENS")
        get_settings.cache_clear()


@pytest.mark.parametrize(
    ("reply", "reason"),
    [
        (Scripted(tool_calls=[_call("search_position", "{\"position\": [1, 2]}")]),
         "search_position"),
        (Scripted(content="I think there is a fire truck."), "without a tool call"),
        (Scripted(tool_calls=[_call("rm_rf", "{}")]), "unknown tool"),
    ],
)  # fmt: skip
def test_invalid_tool_step_falls_back_to_extractive(memory, reply, reason):
    """A step that does not validate ends the model's turn: the extractive path answers."""
    from services.llm.openai import OpenAIBackend
    from tests.llm.fake_openai import fake_openai

    with fake_openai() as (llm_url, state):
        state.script = [reply]
        llm = OpenAIBackend(base_url=llm_url, model="m", max_attempts=1, timeout_s=30)
        res = answer_question(
            MemoryRetriever(memory.store, memory.embedder), "Is there a fire truck?",
            backend="openai", llm=llm, max_rounds=2, llm_max_tokens=64,
        )  # fmt: skip
    fallback = [s for s in res.trace if s.get("step") == "fallback"]
    assert fallback and reason in fallback[0]["reason"]
    assert res.type == "yes_no" and res.yes_no is True  # the extractive answer
    assert res.backend == "openai" and len(state.requests) == 1
