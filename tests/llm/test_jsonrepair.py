"""The repair step on the reply shapes small models actually produce."""

from __future__ import annotations

import pytest

from services.llm.jsonrepair import JSONRepairError, extract_json_object, first_balanced_object


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ('{"answer": "yes"}', {"answer": "yes"}),
        ('```json\n{\n    "answer": "yes"\n}\n```', {"answer": "yes"}),
        ('```\n{"a": 1}\n```', {"a": 1}),
        ('Sure! Here is the JSON: {"a": {"b": [1, 2]}} Hope it helps.', {"a": {"b": [1, 2]}}),
        ('{"a": "text with } and { inside", "b": 2}', {"a": "text with } and { inside", "b": 2}),
        ('{"a": "escaped \\" quote }"}', {"a": 'escaped " quote }'}),
        ('{"a": [1, 2,], "b": 3,}', {"a": [1, 2], "b": 3}),
        ('prose {not json} then {"x": 1}', {"x": 1}),
    ],
)
def test_repairs(text, expected) -> None:
    assert extract_json_object(text) == expected


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("The fire truck is near the bridge.", "no JSON object"),
        ('{"answer": "yes", "evidence": [1, 2', "truncated"),
        ("", "empty"),
        ("[1, 2, 3]", "no JSON object"),
        ('{"a": nan_value}', "no JSON object"),
    ],
)
def test_unrepairable(text, reason) -> None:
    with pytest.raises(JSONRepairError, match=reason):
        extract_json_object(text)


def test_first_balanced_object_skips_unbalanced_prefix() -> None:
    assert first_balanced_object('{ oops "a": 1 {"b": 2}') == '{"b": 2}'
    assert first_balanced_object('x {"b": {"c": 2}} y') == '{"b": {"c": 2}}'
