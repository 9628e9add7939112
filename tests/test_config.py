"""The one settings object: defaults derive from data_dir; env vars and a TOML file override."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from services.config import Settings


def test_defaults_derive_from_data_dir(tmp_path: Path) -> None:
    s = Settings(data_dir=tmp_path)
    assert s.database_url == f"sqlite:///{tmp_path / 'laqa.db'}"
    assert s.blob_root == tmp_path / "blobs"
    assert s.broker_url.startswith("sqla+sqlite:///") and str(tmp_path) in s.broker_url
    assert s.milvus_uri == "http://127.0.0.1:19530" and s.embedded_milvus
    assert s.qa_url == s.gae_url == "http://127.0.0.1:8000"


def test_env_and_toml_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    toml = tmp_path / "laqa.toml"
    toml.write_text('qa_top_k = 7\nllm_backend = "openai"\nport = 9001\n')
    monkeypatch.setenv("LAQA_CONFIG_FILE", str(toml))
    monkeypatch.setenv("LAQA_PORT", "9100")  # env beats the file
    s = Settings(data_dir=tmp_path)
    assert s.qa_top_k == 7 and s.llm_backend == "openai"
    assert s.port == 9100 and s.ingestion_url == "http://127.0.0.1:9100"


def test_external_milvus_is_not_embedded(tmp_path: Path) -> None:
    s = Settings(data_dir=tmp_path, milvus_uri="http://milvus:19530")
    assert not s.embedded_milvus


@pytest.mark.parametrize(
    "field,value", [("qa_top_k", 0), ("llm_backend", "gpt"), ("milvus_collection_prefix", "1x-")]
)
def test_invalid_values_are_refused(tmp_path: Path, field: str, value: object) -> None:
    with pytest.raises(ValidationError):
        Settings(data_dir=tmp_path, **{field: value})
