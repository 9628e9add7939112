"""get_llm: the configured backend, one instance per configuration."""

from __future__ import annotations

from services.config import Settings
from services.llm.base import LLMBackend
from services.llm.factory import get_llm
from services.llm.openai import OpenAIBackend
from services.llm.transformers_local import TransformersBackend, smollm2_location


def test_extractive_means_no_llm() -> None:
    assert get_llm(Settings(llm_backend="extractive")) is None


def test_openai_backend_from_settings_is_shared() -> None:
    s = Settings(llm_backend="openai", llm_base_url="http://127.0.0.1:9/v1", llm_concurrency=4)
    a, b = get_llm(s), get_llm(s)
    assert isinstance(a, OpenAIBackend) and a is b
    assert isinstance(a, LLMBackend)
    assert a.slots.n == 4 and a.url == "http://127.0.0.1:9/v1/chat/completions"
    other = get_llm(Settings(llm_backend="openai", llm_base_url="http://127.0.0.1:10/v1"))
    assert other is not a


def test_transformers_backend_defaults_to_packaged_smollm2() -> None:
    backend = get_llm(Settings(llm_backend="transformers"))
    assert isinstance(backend, TransformersBackend)
    assert smollm2_location() is not None
    assert backend.gguf_file == "SmolLM2-135M-Instruct.Q4_1.gguf"
    assert backend._model is None  # lazily loaded


def test_transformers_backend_rejects_missing_dir(tmp_path) -> None:
    import pytest

    from services.errors import BackendUnavailable

    with pytest.raises(BackendUnavailable, match="not a local directory"):
        TransformersBackend(str(tmp_path / "nope"))
