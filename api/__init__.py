"""Thin FastAPI routers, one module per service, plus ``api.main`` which mounts them all."""
