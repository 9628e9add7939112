"""Both backends for real on the SmolLM2-135M GGUF: in-process and behind `transformers serve`.

The model is tiny: it wraps JSON in code fences (the repair path), and answers prose to prose
prompts, which must end as ``InvalidLLMOutput`` after the retry cap, never as an answer. The
schema hint is off: a 135M model echoes a restated schema back instead of following it.
Token budgets are minimal because this machine generates a few tokens per second under load.
"""

from __future__ import annotations

import pytest

from services.llm.errors import InvalidLLMOutput
from services.llm.jsonrepair import JSONRepairError, extract_json_object
from services.llm.openai import OpenAIBackend

pytestmark = pytest.mark.slow

YES_NO = {
    "type": "object",
    "properties": {"answer": {"type": "string", "enum": ["yes", "no"]}},
    "required": ["answer"],
}
JSON_PROMPT = [{"role": "user", "content": 'Reply with JSON {"answer": "yes"}'}]
COUNT = {
    "type": "object",
    "properties": {"vehicles": {"type": "array", "items": {"type": "string"}, "minItems": 1},
                   "count": {"type": "integer", "minimum": 0}},
    "required": ["vehicles", "count"],
    "additionalProperties": False,
}  # fmt: skip
PROSE_PROMPT = [{"role": "user", "content": "Write a short poem about the sea."}]


def test_local_backend_generates_and_counts_tokens(smollm2_backend) -> None:
    before = smollm2_backend.stats.snapshot()
    text = smollm2_backend.complete_text([{"role": "user", "content": "Say hello."}], max_tokens=4)
    assert isinstance(text, str) and text.strip()
    d = smollm2_backend.stats.diff(smollm2_backend.stats.snapshot(), before)
    assert d["calls"] == 1 and 0 < d["completion_tokens"] <= 4 and d["prompt_tokens"] > 10


def test_local_backend_valid_json_passes(smollm2_backend) -> None:
    out = smollm2_backend.complete_json(JSON_PROMPT, schema=YES_NO, name="yes_no", max_tokens=24)
    assert out == {"answer": "yes"}


def test_local_backend_truncated_json_is_an_invalid_run(smollm2_backend) -> None:
    before = smollm2_backend.stats.snapshot()
    with pytest.raises(InvalidLLMOutput) as err:
        smollm2_backend.complete_json(JSON_PROMPT, schema=YES_NO, name="yes_no", max_tokens=2)
    assert err.value.details["attempts"] == 2
    d = smollm2_backend.stats.diff(smollm2_backend.stats.snapshot(), before)
    assert d["calls"] == 2 and d["invalid_runs"] == 1


def test_serve_valid_json_reply_passes(transformers_serve) -> None:
    llm = OpenAIBackend(
        transformers_serve, model="auto", max_attempts=2, timeout_s=600, schema_hint=False
    )
    assert llm.complete_json(JSON_PROMPT, schema=YES_NO, name="yes_no", max_tokens=24) == {
        "answer": "yes"
    }
    assert llm.stats.calls == 1 and llm.stats.completion_tokens > 0


def test_serve_prose_reply_is_an_invalid_run(transformers_serve) -> None:
    llm = OpenAIBackend(
        transformers_serve, model="auto", max_attempts=2, timeout_s=600, schema_hint=False
    )
    with pytest.raises(InvalidLLMOutput) as err:
        llm.complete_json(PROSE_PROMPT, schema=COUNT, name="vehicles", max_tokens=12)
    assert llm.stats.calls == 2 and llm.stats.invalid_runs == 1
    last = err.value.details["last_reply"]
    assert last.strip()
    with pytest.raises(JSONRepairError):  # it really was not JSON
        extract_json_object(last)


def test_local_backend_default_budget_bounds_generation(smollm2_backend, monkeypatch) -> None:
    """A call that names no ``max_tokens`` generates at most the backend's (llm_max_tokens)."""
    from services.config import Settings
    from services.llm.transformers_local import TransformersBackend

    assert TransformersBackend.from_settings(Settings(llm_max_tokens=3)).max_tokens == 3
    monkeypatch.setattr(smollm2_backend, "max_tokens", 3)
    before = smollm2_backend.stats.snapshot()
    smollm2_backend.complete_text([{"role": "user", "content": "Count from one to fifty."}])
    d = smollm2_backend.stats.diff(smollm2_backend.stats.snapshot(), before)
    assert d["calls"] == 1 and 0 < d["completion_tokens"] <= 3


def test_serve_honours_the_backend_budget(transformers_serve) -> None:
    """Over real HTTP the server stops at the budget it was sent (its own usage count)."""
    llm = OpenAIBackend(transformers_serve, model="auto", timeout_s=600, max_tokens=3)
    llm.complete_text([{"role": "user", "content": "Count from one to fifty."}])
    assert llm.stats.calls == 1 and 0 < llm.stats.completion_tokens <= 3
