"""Collection rounds: the persisted state machine that runs pilots → GAE → MemCen → uploads."""
