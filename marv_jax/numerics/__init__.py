"""Numerics with no vehicle in them: pytree dataclasses (``tree``), vectorisable trigonometry
(``trig``), the fixed-step RK4 scan (``integrate``), the running metrics and crossing times
(``metrics``) and the row schema they fill (``columns``). The bottom floor: imports nothing else
of the package."""
