"""Idempotency keys: a replayed POST answers the first response instead of running again.

``service`` holds the SQL side (claim / complete / release / look up / purge records of the
``idempotency_records`` table); ``api/idempotency.py`` is the HTTP side that calls it.
"""
