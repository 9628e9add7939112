"""Celery workers: the app (``celery_app.py``) and thin tasks over ``services/``."""
