"""LLM backends behind one interface: OpenAI-compatible HTTP servers and local transformers models.

The QA agent, the GAE examiner and the GAE examinee call ``complete_json`` / ``complete_text`` on
whatever ``get_llm(settings)`` returns (``services/llm/factory.py``); every backend parses,
repairs and validates JSON the same way (``jsonrepair.py``, ``validation.py``) and raises
``InvalidLLMOutput`` (``errors.py``) when a model will not produce valid output within the retry
cap.
"""
