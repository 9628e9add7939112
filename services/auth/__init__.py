"""Authentication, roles and per-key rate limits (issue #6)."""
