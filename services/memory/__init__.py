"""The long-horizon memory: Milvus collections of captioned, embedded, posed frames.

``MemoryStore`` (``store.py``) holds the two collections, ``MemoryRetriever`` (``retriever.py``)
is the search view the QA agent and the GAE examinee use, ``connect`` (``client.py``) reaches
Milvus by URI, ``MilvusLiteServer`` (``server.py``) runs the embedded server. Import them from
their modules; this package import stays light.
"""
