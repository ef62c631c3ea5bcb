"""The persistent compilation cache: JAX's own (``jax_compilation_cache_dir``), on by default.

A campaign's kernel takes 7–20 s to compile on a 2-core machine; with the cache a second run of
the same campaign *shape* (the same static structure, batch and devices: dispersed values, the
seed and the sample count do not enter) loads the compiled program instead. The cache lives in
``$MARV_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/marv_jax/jax`` (``~/.cache/marv_jax/jax``).
``MARV_CACHE_DIR=off`` (or ``--no-cache`` on the command line) switches it off. An entry holds
one compiled XLA executable; JAX keys it by the program, the compile options, the backend and
the jax/jaxlib versions, so a stale entry is never loaded. Delete the folder to reclaim space.

:func:`counter` counts JAX's cache hits and misses per thread while a block compiles, so that a
manifest can say which of its kernels were loaded and which were compiled.

JAX is imported inside the functions: importing this module costs nothing.
"""

from __future__ import annotations

import contextlib
import os
import threading
from pathlib import Path

OFF = ("off", "0", "none", "false", "no")
_STATE = {"dir": None, "configured": False, "listening": False, "disabled": False}
_COUNTS: dict[int, dict[str, int]] = {}
_EVENTS = {"/jax/compilation_cache/cache_hits": "hits",
           "/jax/compilation_cache/cache_misses": "misses"}


def default_dir() -> Path | None:
    """The cache folder this process would use (None: switched off by ``MARV_CACHE_DIR``)."""
    env = os.environ.get("MARV_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in OFF or not env.strip() else Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base).expanduser() / "marv_jax" / "jax"


def configure(enabled: bool = True, path: str | Path | None = None) -> Path | None:
    """Point JAX's persistent compilation cache at ``path`` (default :func:`default_dir`), or
    leave it off (``enabled=False``). Idempotent; returns the folder in use (None when off).

    Every program is cached, however short its compile (``jax_persistent_cache_min_compile_
    time_secs = 0``): the small jitted helpers of a run (sample keys, uniforms) add up too.
    """
    import jax

    target = (Path(path) if path is not None else default_dir()) if enabled else None
    if _STATE["configured"] and target == _STATE["dir"]:
        return target
    if target is not None:
        try:
            target.mkdir(parents=True, exist_ok=True)
        except OSError:
            target = None  # an unwritable cache is no cache, never an error
    if target is None:
        if _STATE["dir"] is not None:
            jax.config.update("jax_compilation_cache_dir", None)
            _reset()
        _STATE.update(dir=None, configured=True)
        return None
    jax.config.update("jax_compilation_cache_dir", str(target))
    _reset()  # JAX decides once per process whether its cache is used: at the first compile
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    _STATE.update(dir=target, configured=True)
    _listen()
    return target


def disable() -> None:
    """Switch the cache off for this process (``--no-cache``) without importing JAX now: the
    first :func:`ensure_configured` then leaves it off."""
    _STATE["disabled"] = True


def ensure_configured() -> Path | None:
    """:func:`configure` with the defaults unless this process configured the cache already
    (the library default: a campaign run from Python uses the cache like ``marv run``)."""
    if _STATE["configured"]:
        return _STATE["dir"]
    return configure(default_dir() is not None and not _STATE["disabled"])


def _reset() -> None:
    try:
        from jax.experimental.compilation_cache import compilation_cache

        compilation_cache.reset_cache()
    except (ImportError, AttributeError):  # pragma: no cover — an older or newer JAX
        pass


def current_dir() -> Path | None:
    return _STATE["dir"]


def _listen() -> None:
    if _STATE["listening"]:
        return
    import jax

    def on_event(event: str, **_kwargs) -> None:
        name = _EVENTS.get(event)
        if name is not None:
            counts = _COUNTS.get(threading.get_ident())
            if counts is not None:
                counts[name] += 1

    jax.monitoring.register_event_listener(on_event)
    _STATE["listening"] = True


@contextlib.contextmanager
def counter():
    """Count this thread's persistent-cache hits and misses inside the block:
    ``with counter() as n: ...`` then ``n == {'hits': h, 'misses': m}``."""
    counts = {"hits": 0, "misses": 0}
    tid = threading.get_ident()
    outer = _COUNTS.get(tid)
    _COUNTS[tid] = counts
    try:
        yield counts
    finally:
        if outer is None:
            _COUNTS.pop(tid, None)
        else:
            _COUNTS[tid] = outer
            for k, v in counts.items():
                outer[k] += v


def _marker(shape) -> Path | None:
    import hashlib

    if _STATE["dir"] is None:
        return None
    digest = hashlib.sha256(repr(shape).encode()).hexdigest()[:32]
    return _STATE["dir"] / "marv_shapes" / digest


def seen(shape) -> bool:
    """Whether a run of this process's cache folder compiled a kernel of ``shape`` (any
    hashable description) before: a hint for scheduling compiles, never for correctness."""
    path = _marker(shape)
    return path is not None and path.exists()


def remember(shape) -> None:
    """Record that ``shape`` was compiled into the cache (see :func:`seen`)."""
    path = _marker(shape)
    if path is not None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.touch()
        except OSError:
            pass


def describe(counts: dict[str, int]) -> str:
    """'hit', 'miss', 'off' or 'mixed' for a kernel's compile."""
    if _STATE["dir"] is None:
        return "off"
    if counts["misses"] == 0 and counts["hits"] > 0:
        return "hit"
    if counts["hits"] == 0:
        return "miss"
    return "mixed"
