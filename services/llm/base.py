"""What every LLM backend offers, and the JSON loop they share.

A backend only has to turn messages into text (``_generate``); asking for JSON, repairing and
validating the reply, re-asking with the error, and giving up with ``InvalidLLMOutput`` after
``max_attempts`` happen here, identically for HTTP servers and local models.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from services.errors import InvalidInput
from services.llm.errors import InvalidLLMOutput
from services.llm.jsonrepair import JSONRepairError, extract_json_object
from services.llm.validation import SchemaValidationError, validate

Message = dict[str, Any]  # OpenAI chat format: {"role": "system"|"user"|"assistant", "content"}
ROLES = {"system", "user", "assistant", "tool"}
MAX_REPLY_IN_ERROR = 500


@dataclass
class Generation:
    """One model reply: its text, why it stopped, and the token counts it cost."""

    text: str
    finish_reason: str | None = None
    prompt_tokens: int = 0
    completion_tokens: int = 0
    tool_calls: list[dict[str, Any]] = field(default_factory=list)


class LLMStats:
    """Counters for overhead accounting (the GAE's N_LLM and T_gen); thread-safe.

    Take ``snapshot()`` before and after a piece of work and subtract to attribute its cost.
    """

    FIELDS = (
        "calls",
        "prompt_tokens",
        "completion_tokens",
        "invalid_replies",
        "invalid_runs",
        "errors",
        "latency_s",
    )

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.calls = 0  # requests that reached the model
        self.prompt_tokens = 0
        self.completion_tokens = 0
        self.invalid_replies = 0  # replies that failed to parse or validate (then re-asked)
        self.invalid_runs = 0  # complete_json calls that ended in InvalidLLMOutput
        self.errors = 0  # transport / server failures
        self.latency_s = 0.0  # wall time spent waiting on the model

    def add(self, **counts: float) -> None:
        with self._lock:
            for name, value in counts.items():
                setattr(self, name, getattr(self, name) + value)

    def snapshot(self) -> dict[str, float]:
        with self._lock:
            return {name: getattr(self, name) for name in self.FIELDS}

    @staticmethod
    def diff(after: dict[str, float], before: dict[str, float]) -> dict[str, float]:
        return {k: after[k] - before.get(k, 0) for k in after}

    def __repr__(self) -> str:
        return f"LLMStats({self.snapshot()})"


@runtime_checkable
class LLMBackend(Protocol):
    """The interface the QA agent, the GAE examiner and the examinee are written against.

    ``max_tokens=None`` means the backend's own reply budget (``llm_max_tokens``), so callers
    that do not care (the GAE examiner) follow the deployment's setting.
    """

    name: str
    model: str
    stats: LLMStats

    def complete_text(
        self,
        messages: str | Sequence[Message],
        *,
        max_tokens: int | None = None,
        temperature: float = 0.0,
    ) -> str: ...

    def complete_json(
        self,
        messages: str | Sequence[Message],
        schema: dict[str, Any],
        *,
        name: str = "reply",
        max_tokens: int | None = None,
        temperature: float = 0.0,
    ) -> dict[str, Any]: ...


def check_messages(messages: str | Sequence[Message]) -> list[Message]:
    """Copy and validate chat messages (role and content), naming the bad one.

    A plain string is taken as one user message.
    """
    if isinstance(messages, str):
        messages = [{"role": "user", "content": messages}] if messages.strip() else []
    if not messages:
        raise InvalidInput("messages must not be empty", details={"field": "messages"})
    out = []
    for i, m in enumerate(messages):
        if not isinstance(m, dict) or m.get("role") not in ROLES:
            raise InvalidInput(
                f"messages[{i}].role must be one of {sorted(ROLES)}",
                details={"field": f"messages[{i}].role"},
            )
        content = m.get("content")
        if not isinstance(content, str | list) and not m.get("tool_calls"):
            raise InvalidInput(
                f"messages[{i}].content must be a string", details={"field": f"messages[{i}]"}
            )
        out.append(dict(m))
    return out


def check_sampling(max_tokens: int, temperature: float) -> None:
    if isinstance(max_tokens, bool) or not isinstance(max_tokens, int) or max_tokens < 1:
        raise InvalidInput("max_tokens must be a positive integer", details={"field": "max_tokens"})
    if not isinstance(temperature, int | float) or not 0.0 <= float(temperature) <= 2.0:
        raise InvalidInput("temperature must be in [0, 2]", details={"field": "temperature"})


def json_instruction(schema: dict[str, Any], name: str) -> str:
    return (
        f"Reply with exactly one JSON object named {name!r} that matches this JSON schema, "
        "with no prose and no code fences:\n" + json.dumps(schema, separators=(",", ":"))
    )


def with_json_instruction(
    messages: list[Message], schema: dict[str, Any], name: str
) -> list[Message]:
    """Put the schema into the system message too: many servers ignore ``response_format``."""
    note = json_instruction(schema, name)
    if messages and messages[0]["role"] == "system" and isinstance(messages[0]["content"], str):
        first = {**messages[0], "content": messages[0]["content"] + "\n\n" + note}
        return [first, *messages[1:]]
    return [{"role": "system", "content": note}, *messages]


def parse_reply(gen: Generation, schema: dict[str, Any]) -> dict[str, Any]:
    """Repair and validate one reply; raises ValueError with the reason when it fails."""
    try:
        value = extract_json_object(gen.text)
    except JSONRepairError as exc:
        if gen.finish_reason == "length":
            raise JSONRepairError(f"{exc} (the reply hit max_tokens)") from exc
        raise
    validate(value, schema)
    return value


def json_loop(
    generate: Callable[[list[Message]], Generation],
    messages: list[Message],
    *,
    schema: dict[str, Any],
    name: str,
    max_attempts: int,
    stats: LLMStats,
) -> dict[str, Any]:
    """Ask, repair, validate; on failure re-ask with the error, up to ``max_attempts`` times.

    Raises ``InvalidLLMOutput`` (details: schema name, attempts, every error, the last reply).
    """
    if not isinstance(schema, dict) or not schema:
        raise InvalidInput(
            "schema must be a non-empty JSON schema object", details={"field": "schema"}
        )
    convo = list(messages)
    errors: list[str] = []
    last_text = ""
    for _attempt in range(max_attempts):
        gen = generate(convo)
        last_text = gen.text
        try:
            return parse_reply(gen, schema)
        except (JSONRepairError, SchemaValidationError) as exc:
            errors.append(str(exc))
            stats.add(invalid_replies=1)
            convo = [
                *messages,
                {"role": "assistant", "content": gen.text[:2000]},
                {
                    "role": "user",
                    "content": f"That reply was invalid ({exc}). "
                    "Answer again with only the JSON object that matches the schema.",
                },
            ]
    stats.add(invalid_runs=1)
    raise InvalidLLMOutput(
        f"the model gave no valid {name!r} JSON in {max_attempts} attempts: {errors[-1]}",
        details={
            "name": name,
            "attempts": max_attempts,
            "errors": errors,
            "last_reply": last_text[:MAX_REPLY_IN_ERROR],
        },
    )


def complete_json_with(
    generate: Callable[[list[Message], int, float], Generation],
    messages: str | Sequence[Message],
    schema: dict[str, Any],
    *,
    name: str,
    max_tokens: int,
    temperature: float,
    schema_hint: bool,
    max_attempts: int,
    stats: LLMStats,
) -> dict[str, Any]:
    """``complete_json`` of every backend: check the request, add the schema hint, run the
    repair loop over ``generate(messages, max_tokens, temperature)``."""
    check_sampling(max_tokens, temperature)
    convo = check_messages(messages)
    if schema_hint:
        convo = with_json_instruction(convo, schema, name)
    return json_loop(
        lambda msgs: generate(msgs, max_tokens, float(temperature)),
        convo,
        schema=schema,
        name=name,
        max_attempts=max_attempts,
        stats=stats,
    )


class Slots:
    """``N_inf`` inference slots: at most ``n`` requests in flight per backend instance."""

    def __init__(self, n: int) -> None:
        self.n = n
        self._sem = threading.BoundedSemaphore(n)
        self._lock = threading.Lock()
        self.in_flight = 0
        self.peak = 0

    @contextmanager
    def hold(self) -> Iterator[None]:
        with self._sem:
            with self._lock:
                self.in_flight += 1
                self.peak = max(self.peak, self.in_flight)
            try:
                yield
            finally:
                with self._lock:
                    self.in_flight -= 1


@contextmanager
def timed(stats: LLMStats) -> Iterator[None]:
    t0 = time.perf_counter()
    try:
        yield
    finally:
        stats.add(latency_s=time.perf_counter() - t0)
