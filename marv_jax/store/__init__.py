"""The results directory on disk: atomic file writing and history frames (``io``), reading and
verifying a run's folder (``results``). JAX-free: the analysis reads a store without starting
JAX."""
