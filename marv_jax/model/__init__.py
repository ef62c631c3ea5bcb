"""The physics and the flight software for ONE vehicle (docs/model.md §1–§9): every parameter
pytree in ``types``; pure functions ``f(p, x, ...)``, parameters first; ``simulate.run`` flies one
scenario. Imports only ``numerics``; nothing here is batched (the one ``vmap`` is the engine's)."""
