"""Cross-cutting observability: request ids, JSON logs, Prometheus metrics, readiness checks.

Nothing here imports FastAPI: ``api/app_factory.py`` wires these pieces into every service app,
and workers, the CLI and benchmarks can call the same helpers (see ``docs/observability.md``).
"""
