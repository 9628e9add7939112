"""LLM backends behind one interface: OpenAI-compatible HTTP servers and local transformers models.

The QA agent, the GAE examiner and the GAE examinee call ``complete_json`` / ``complete_text`` on
whatever ``get_llm(settings)`` returns (``factory.py``); every backend parses, repairs and
validates JSON the same way (``jsonrepair.py``, ``validation.py``) and raises
``InvalidLLMOutput`` (``errors.py``) when a model will not produce valid output within the retry
cap. Backends themselves (and torch / httpx) are imported only when one is built.
"""

from services.llm.base import LLMBackend, LLMStats, Message
from services.llm.errors import InvalidLLMOutput
from services.llm.factory import get_llm

__all__ = ["InvalidLLMOutput", "LLMBackend", "LLMStats", "Message", "get_llm"]
