"""Getting one JSON object out of what a chat model actually writes.

Models asked for JSON wrap it in code fences, put prose around it, or leave trailing commas.
These are repaired. Truncated JSON is *not* completed: guessing the missing tail would turn an
invalid run into a made-up answer.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from typing import Any

_FENCE = re.compile(r"```[A-Za-z0-9_-]*\s*\n?(.*?)```", re.DOTALL)
MAX_SCAN_CHARS = 50_000
_TRAILING_COMMA = re.compile(r",(\s*[}\]])")


class JSONRepairError(ValueError):
    """No JSON object could be recovered; the message says why."""


def _balanced_from(text: str, start: int) -> str | None:
    """The ``{...}`` starting at ``start`` if its braces balance outside string literals."""
    depth = 0
    in_str = False
    escape = False
    for i in range(start, len(text)):
        ch = text[i]
        if in_str:
            if escape:
                escape = False
            elif ch == "\\":
                escape = True
            elif ch == '"':
                in_str = False
        elif ch == '"':
            in_str = True
        elif ch == "{":
            depth += 1
        elif ch == "}":
            depth -= 1
            if depth == 0:
                return text[start : i + 1]
    return None


def balanced_objects(text: str) -> Iterator[str]:
    """Every balanced ``{...}`` candidate, leftmost first, skipping ones nested in a previous."""
    pos = text.find("{")
    while pos != -1:
        obj = _balanced_from(text, pos)
        if obj is not None:
            yield obj
            pos = text.find("{", pos + len(obj))
        else:
            pos = text.find("{", pos + 1)


def first_balanced_object(text: str) -> str | None:
    """The first ``{...}`` substring whose braces balance outside string literals."""
    return next(balanced_objects(text), None)


def _loads_object(candidate: str) -> dict[str, Any] | None:
    for attempt in (candidate, _TRAILING_COMMA.sub(r"\1", candidate)):
        try:
            value = json.loads(attempt)
        except json.JSONDecodeError:
            continue
        if isinstance(value, dict):
            return value
    return None


def extract_json_object(text: str) -> dict[str, Any]:
    """Parse ``text`` as one JSON object, repairing fences, surrounding prose, trailing commas.

    Raises ``JSONRepairError`` when nothing parses: prose, truncated output, or a non-object.
    """
    if not isinstance(text, str) or not text.strip():
        raise JSONRepairError("empty reply")
    candidates = [text.strip()]
    candidates += [m.group(1).strip() for m in _FENCE.finditer(text)]
    for c in list(candidates):
        candidates.extend(balanced_objects(c[:MAX_SCAN_CHARS]))
    for c in candidates:
        value = _loads_object(c)
        if value is not None:
            return value
    if "{" in text and first_balanced_object(text) is None:
        raise JSONRepairError("truncated JSON: an object is opened but never closed")
    raise JSONRepairError("no JSON object in the reply")
