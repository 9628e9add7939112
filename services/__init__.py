"""LAQA domain logic. Every subpackage is importable without HTTP (no FastAPI in here)."""
