"""The long-horizon memory: Milvus collections of captioned, embedded, posed frames."""
