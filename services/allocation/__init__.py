"""MemCen resource allocation (paper §II-B, §IV): which UAVs upload their memory, at what power.

Entry point: ``services.allocation.solvers.solve(instance, solver="pso")``; the problem model is
in ``problem.py``, the exact feasibility test in ``feasibility.py``.
"""
