"""The built-in JSON-schema validator on the schemas LAQA's agents use."""

from __future__ import annotations

import pytest
from pydantic import BaseModel, Field

from services.llm.validation import SchemaValidationError, is_valid, validate

ANSWER = {
    "type": "object",
    "properties": {
        "answer": {"type": "string", "enum": ["yes", "no", "unknown"]},
        "position": {"type": ["array", "null"], "items": {"type": "number"}, "minItems": 2,
                     "maxItems": 2},
        "evidence": {"type": "array", "items": {"type": "integer", "minimum": 0}},
        "confidence": {"type": "number", "minimum": 0, "maximum": 1},
    },
    "required": ["answer", "evidence"],
    "additionalProperties": False,
}  # fmt: skip


@pytest.mark.parametrize(
    "value",
    [
        {"answer": "yes", "evidence": [1, 2]},
        {"answer": "no", "evidence": [], "position": None, "confidence": 0.5},
        {"answer": "unknown", "evidence": [3], "position": [1.5, -2]},
    ],
)
def test_valid(value) -> None:
    validate(value, ANSWER)


@pytest.mark.parametrize(
    ("value", "where"),
    [
        ({"evidence": []}, "answer"),
        ({"answer": "maybe", "evidence": []}, "maybe"),
        ({"answer": "yes", "evidence": ["a"]}, "$.evidence[0]"),
        ({"answer": "yes", "evidence": [-1]}, "minimum"),
        ({"answer": "yes", "evidence": [], "position": [1]}, "fewer than 2"),
        ({"answer": "yes", "evidence": [], "confidence": 2}, "maximum"),
        ({"answer": "yes", "evidence": [], "extra": 1}, "extra"),
        ({"answer": True, "evidence": []}, "expected string"),
    ],
)
def test_invalid_names_the_path(value, where) -> None:
    with pytest.raises(SchemaValidationError, match=where.replace("$", r"\$").replace("[", r"\[")):
        validate(value, ANSWER)


def test_pydantic_schema_with_refs() -> None:
    class Pair(BaseModel):
        question: str = Field(min_length=3)
        answer: bool

    class Exam(BaseModel):
        pairs: list[Pair]
        kind: str | None = None

    schema = Exam.model_json_schema()
    assert "$defs" in schema
    assert is_valid({"pairs": [{"question": "Is it?", "answer": True}]}, schema)
    assert not is_valid({"pairs": [{"question": "Is", "answer": True}]}, schema)
    assert not is_valid({"pairs": [{"question": "Is it?", "answer": "yes"}]}, schema)
    assert is_valid({"pairs": [], "kind": None}, schema)
    assert not is_valid({"pairs": [], "kind": 3}, schema)


def test_bool_is_not_a_number_and_integral_float_is_integer() -> None:
    assert not is_valid(True, {"type": "number"})
    assert is_valid(3.0, {"type": "integer"})
    assert not is_valid(3.5, {"type": "integer"})
    assert not is_valid(1, {"oneOf": [{"type": "integer"}, {"type": "number"}]})
