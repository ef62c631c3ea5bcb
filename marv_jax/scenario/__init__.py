"""What the user writes: the YAML schema (``config``), validated with pydantic and converted to
SI in exactly one place (``config.to_params``). JAX-free at import; imports ``model.types`` and
``numerics.columns``."""
