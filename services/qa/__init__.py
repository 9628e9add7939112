"""Question answering over the global memory: parser, lexicon, extractive reader, agent, /ask."""
