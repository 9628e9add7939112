"""Memory ingestion: UAV frames and pilots → SQL rows + blobs → captions → embeddings → Milvus."""
