"""Relational storage: the declarative ``Base``, engines and sessions, and the core ORM models."""
