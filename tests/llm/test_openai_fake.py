"""OpenAIBackend over real HTTP against the FAKE scripted server: fallbacks, retries, errors."""

from __future__ import annotations

import threading
import time

import pytest

from services.errors import BackendUnavailable, InvalidInput
from services.llm.errors import InvalidLLMOutput
from services.llm.openai import OpenAIBackend
from services.memory.server import free_port
from tests.llm.fake_openai import FakeState, Scripted, fake_openai

SCHEMA = {
    "type": "object",
    "properties": {"answer": {"type": "string", "enum": ["yes", "no"]}},
    "required": ["answer"],
}
ASK = [{"role": "user", "content": "Is there a fire truck?"}]


def test_json_schema_request_and_valid_reply() -> None:
    with fake_openai() as (url, state):
        state.script = [Scripted(content='{"answer": "yes"}')]
        llm = OpenAIBackend(url, model="m1")
        assert llm.complete_json(ASK, schema=SCHEMA, name="yes_no") == {"answer": "yes"}
        body = state.requests[0]
        assert body["model"] == "m1"
        assert body["response_format"]["type"] == "json_schema"
        assert body["response_format"]["json_schema"]["schema"] == SCHEMA
        assert body["response_format"]["json_schema"]["name"] == "yes_no"
        assert "JSON schema" in body["messages"][0]["content"]  # also stated in the prompt
        snap = llm.stats.snapshot()
        assert snap["calls"] == 1 and snap["prompt_tokens"] == 11 and snap["completion_tokens"] == 7


def test_falls_back_to_json_object_like_llama_cpp() -> None:
    with fake_openai(FakeState(reject_formats={"json_schema"})) as (url, state):
        state.script = [Scripted(content='{"answer": "no"}'), Scripted(content='{"answer": "yes"}')]
        llm = OpenAIBackend(url, model="m")
        assert llm.complete_json(ASK, schema=SCHEMA, name="a") == {"answer": "no"}
        kinds = [r["response_format"]["type"] for r in state.requests]
        assert kinds == ["json_schema", "json_object"]
        assert state.requests[1]["response_format"]["schema"] == SCHEMA
        assert llm.json_mode == "json_object"
        llm.complete_json(ASK, schema=SCHEMA, name="a")  # remembered: no second 400
        assert state.requests[2]["response_format"]["type"] == "json_object"


def test_falls_back_to_no_response_format() -> None:
    with fake_openai(FakeState(reject_formats={"json_schema", "json_object"})) as (url, state):
        state.script = [Scripted(content='{"answer": "yes"}')]
        llm = OpenAIBackend(url, model="m")
        assert llm.complete_json(ASK, schema=SCHEMA, name="a") == {"answer": "yes"}
        assert "response_format" not in state.requests[-1]
        assert llm.json_mode == "none"


def test_prose_then_valid_is_repaired_by_reasking() -> None:
    with fake_openai() as (url, state):
        state.script = [
            Scripted(content="I think there is a fire truck."),
            Scripted(content='Here you go:\n```json\n{"answer": "yes"}\n```'),
        ]
        llm = OpenAIBackend(url, model="m", max_attempts=3)
        assert llm.complete_json(ASK, schema=SCHEMA, name="a") == {"answer": "yes"}
        retry_msgs = state.requests[1]["messages"]
        assert retry_msgs[-2] == {"role": "assistant", "content": "I think there is a fire truck."}
        assert "invalid" in retry_msgs[-1]["content"]
        assert llm.stats.invalid_replies == 1 and llm.stats.invalid_runs == 0


@pytest.mark.parametrize(
    "bad",
    [
        "no json at all",
        '{"answer": "maybe"}',  # parses, fails the schema
        '{"answer": "ye',  # truncated
    ],
)
def test_invalid_after_retry_cap(bad) -> None:
    with fake_openai(FakeState(default=Scripted(content=bad, finish_reason="length"))) as (
        url,
        state,
    ):
        llm = OpenAIBackend(url, model="m", max_attempts=2)
        with pytest.raises(InvalidLLMOutput) as err:
            llm.complete_json(ASK, schema=SCHEMA, name="yes_no")
        assert len(state.requests) == 2
        assert err.value.details["attempts"] == 2
        assert err.value.details["last_reply"] == bad
        assert err.value.status_code == 502
        assert llm.stats.invalid_runs == 1


def test_server_500_is_retried_then_succeeds() -> None:
    with fake_openai() as (url, state):
        state.script = [Scripted(status=500), Scripted(content='{"answer": "no"}')]
        llm = OpenAIBackend(url, model="m", max_attempts=3)
        assert llm.complete_json(ASK, schema=SCHEMA, name="a") == {"answer": "no"}
        assert llm.stats.errors == 1


@pytest.mark.parametrize(
    ("scripted", "message"),
    [
        (Scripted(status=503), "HTTP 503"),
        (Scripted(raw="<html>oops</html>"), "not JSON"),
        (Scripted(delay_s=3.0, content="{}"), "timed out"),
    ],
)
def test_persistent_server_faults_are_backend_unavailable(scripted, message) -> None:
    with fake_openai(FakeState(default=scripted)) as (url, state):
        llm = OpenAIBackend(url, model="m", max_attempts=2, timeout_s=1.0)
        with pytest.raises(BackendUnavailable, match=message) as err:
            llm.complete_text(ASK, max_tokens=5)
        assert err.value.status_code == 503
        assert len(state.requests) == 2


def test_no_server_is_backend_unavailable() -> None:
    llm = OpenAIBackend(f"http://127.0.0.1:{free_port()}/v1", model="m", max_attempts=2)
    t0 = time.monotonic()
    with pytest.raises(BackendUnavailable, match="cannot connect"):
        llm.complete_json(ASK, schema=SCHEMA, name="a")
    assert time.monotonic() - t0 < 10


def test_4xx_other_than_format_is_invalid_input() -> None:
    with fake_openai(FakeState(default=Scripted(status=404))) as (url, _state):
        llm = OpenAIBackend(url, model="m")
        with pytest.raises(InvalidInput, match="HTTP 404"):
            llm.complete_text(ASK)


def test_auto_model_is_discovered() -> None:
    with fake_openai(FakeState(model="served/model:1")) as (url, state):
        llm = OpenAIBackend(url, model="auto")
        assert llm.complete_text(ASK) == '{"ok": true}'
        assert state.requests[0]["model"] == "served/model:1"


def test_bad_arguments_are_refused_before_any_request() -> None:
    with fake_openai() as (url, state):
        llm = OpenAIBackend(url, model="m")
        with pytest.raises(InvalidInput, match="messages"):
            llm.complete_text([])
        with pytest.raises(InvalidInput, match="role"):
            llm.complete_text([{"role": "wizard", "content": "x"}])
        with pytest.raises(InvalidInput, match="max_tokens"):
            llm.complete_text(ASK, max_tokens=0)
        with pytest.raises(InvalidInput, match="temperature"):
            llm.complete_text(ASK, temperature=float("nan"))
        with pytest.raises(InvalidInput, match="schema"):
            llm.complete_json(ASK, schema={}, name="a")
        assert state.requests == []


def test_concurrency_slots_cap_requests_in_flight() -> None:
    with fake_openai(FakeState(default=Scripted(content="{}", delay_s=0.3))) as (url, _state):
        llm = OpenAIBackend(url, model="m", concurrency=2)
        threads = [threading.Thread(target=llm.complete_text, args=(ASK,)) for _ in range(6)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert llm.slots.peak == 2
        assert llm.stats.calls == 6


def test_tool_calls_are_parsed_and_repaired() -> None:
    call = {
        "id": "c1",
        "type": "function",
        "function": {"name": "search_text", "arguments": '```json\n{"query": "fire truck"}\n```'},
    }
    with fake_openai() as (url, state):
        state.script = [Scripted(content=None, tool_calls=[call], finish_reason="tool_calls")]
        llm = OpenAIBackend(url, model="m")
        tools = [{"type": "function", "function": {"name": "search_text", "parameters": {}}}]
        gen = llm.complete_tools(ASK, tools=tools)
        assert gen.tool_calls == [
            {"id": "c1", "name": "search_text", "arguments": {"query": "fire truck"}}
        ]
        assert state.requests[0]["tools"] == tools


def test_plain_string_prompt_and_positional_schema() -> None:
    with fake_openai() as (url, state):
        state.script = [Scripted(content='{"answer": "no"}')]
        llm = OpenAIBackend(url, model="m")
        assert llm.complete_json("Is there a fire truck?", SCHEMA) == {"answer": "no"}
        assert state.requests[0]["messages"][-1] == {
            "role": "user",
            "content": "Is there a fire truck?",
        }
        with pytest.raises(InvalidInput, match="messages"):
            llm.complete_json("   ", SCHEMA)


def test_schema_hint_can_be_turned_off() -> None:
    with fake_openai() as (url, state):
        state.script = [Scripted(content='{"answer": "no"}')]
        llm = OpenAIBackend(url, model="m", schema_hint=False)
        llm.complete_json(ASK, SCHEMA)
        assert state.requests[0]["messages"] == ASK
        assert state.requests[0]["response_format"]["json_schema"]["schema"] == SCHEMA


def test_max_tokens_setting_reaches_the_request_body() -> None:
    """``llm_max_tokens`` is the budget of calls that name none; an explicit one wins."""
    from services.config import Settings
    from services.llm.factory import get_llm

    with fake_openai() as (url, state):
        llm = get_llm(Settings(llm_backend="openai", llm_base_url=url, llm_model="m",
                               llm_max_tokens=99))  # fmt: skip
        assert isinstance(llm, OpenAIBackend) and llm.max_tokens == 99
        replies = ['{"answer": "no"}', "fine", "no tools", '{"answer": "yes"}']
        state.script = [Scripted(content=c) for c in replies]
        assert llm.complete_json(ASK, SCHEMA) == {"answer": "no"}  # as the GAE examiner calls
        assert llm.complete_text(ASK) == "fine"
        llm.complete_tools(ASK, tools=[])
        llm.complete_json(ASK, SCHEMA, max_tokens=7)
        assert [r["max_tokens"] for r in state.requests] == [99, 99, 99, 7]
        # another budget is another backend, not the cached one
        other = get_llm(Settings(llm_backend="openai", llm_base_url=url, llm_model="m",
                                 llm_max_tokens=5))  # fmt: skip
        assert other is not llm and other.max_tokens == 5
    with pytest.raises(InvalidInput):
        OpenAIBackend("http://127.0.0.1:1/v1", model="m", max_tokens=0)
