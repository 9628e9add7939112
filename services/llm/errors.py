"""The one LLM-specific error: a model that would not produce valid output.

Distinct from ``BackendUnavailable`` (nobody answered) and from a wrong answer (valid output
that is false): the GAE scores it as an *invalid run*, never as an examinee mistake.
"""

from __future__ import annotations

from services.errors import AppError


class InvalidLLMOutput(AppError):
    """The model's replies failed to parse or validate on every allowed attempt (502)."""

    status_code = 502
    code = "invalid_llm_output"
