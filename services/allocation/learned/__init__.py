"""Learned MemCen solvers: L2M (imitates PSO, §IV-B) and DQN (reward-only, feasibility mask).

Both register themselves in ``services.allocation.solvers`` when their module is imported (the
registry imports them lazily) and share the scale-free slot features of ``features.py``.
"""
