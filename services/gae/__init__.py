"""Generative adversarial exam (§III): candidate pilots write an exam, the global memory sits it."""
