"""The jobs table: the source of truth for long-running work (GAE exams), whatever the broker.

Celery's own result state cannot be trusted for this (the SQLite transport never redelivers a job
whose worker died and reports ``PENDING`` for unknown ids), so every job is a row with a state,
a heartbeat, an attempt count, a lease token, progress, a result and an error.
"""
