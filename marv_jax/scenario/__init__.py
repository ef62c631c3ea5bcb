"""What the user writes: the YAML schema (``config``, a package of one concept a module),
validated with pydantic and converted to SI in exactly one place (``config.params.to_params``),
and docs/yaml.md's key reference generated from it (``docs``). JAX-free at import; imports
``model.types`` and ``model.columns``."""
