"""The persistent compilation cache: JAX's own (``jax_compilation_cache_dir``), on by default.

A campaign's kernel takes 7–20 s to compile on a 2-core machine; with the cache a second run of
the same campaign *shape* (the same static structure, batch and devices: dispersed values, the
seed and the sample count do not enter) loads the compiled program instead. The cache lives in
``$MARV_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/marv_jax/jax`` (``~/.cache/marv_jax/jax``).
``MARV_CACHE_DIR=off`` (or ``--no-cache`` on the command line) switches it off. An entry holds
one compiled XLA executable; JAX keys it by the program, the compile options, the backend and
the jax/jaxlib versions, so a stale entry is never loaded.

**Its size is bounded.** Every edit of the package and every new campaign shape adds entries
(≈ 1–5 MB of executables and ≈ 300 KB of exported program a kernel). JAX's executables and the
exported programs are each kept under ``MARV_CACHE_MAX_MB`` (default :data:`DEFAULT_MAX_MB`;
``-1``: no bound), the least recently used entries deleted first: JAX's own LRU eviction
(``jax_compilation_cache_max_size``, with the ``filelock`` package it needs) for the
executables, :func:`evict_exports` for ``marv_export/`` (a loaded entry counts as used). An
evicted entry is only a later recompile. Deleting the folder is always safe.

:func:`counter` counts JAX's cache hits and misses per thread while a block compiles, so that a
manifest can say which of its kernels were loaded and which were compiled.

**Exported programs** (``marv_export/`` in the same folder). JAX's cache skips XLA's compile but
not JAX's trace and lowering of the model (≈ 2–4 s a kernel on 2 cores). So a campaign kernel
is also kept as its exported program (``jax.export``: the lowered StableHLO, serialised): a
later run deserialises it and compiles it — a hit in JAX's cache — without tracing the model.
An entry is keyed by :func:`export_key`: the kernel's whole static description (the plant's
tree structure, the dispersed leaves, the abstract inputs, batch, devices, dtype, JAX's flags)
*and* :func:`source_hash`, a hash of every source file of this package, :func:`code_hash`, a
hash of the code the trace reaches *as it is in memory* (so a law patched in from outside the
package — a monkeypatched function in a notebook, a plug-in — is another key), and
the jax/jaxlib versions — so an edited model, a patched law, another JAX or another campaign
shape never loads a stale program. (Hashing the traced program itself, its jaxpr or
StableHLO text, would see everything but needs the trace, ≈ 2–4 s a kernel, that the export
exists to skip; :func:`code_hash` costs ≈ 20 ms. What it cannot see is listed there; with
such code, switch the cache off.) The entry repeats its key's text and is used only if that
matches too. The gradient studies' programs (``worst_case.Search``: ``marv dgsm``, ``marv
worst-case``) go the same way (:func:`exported_program`), keyed by their own static
description. Off with the cache (``MARV_CACHE_DIR=off``, ``--no-cache``). Serialisation needs
the ``flatbuffers`` package (a dependency); without it the kernels are traced as before.

JAX is imported inside the functions: importing this module costs nothing.
"""

from __future__ import annotations

import collections
import contextlib
import enum
import functools
import hashlib
import os
import pickle
import sys
import threading
import types
from pathlib import Path

OFF = ("off", "0", "none", "false", "no")
DEFAULT_MAX_MB = 2048  # per store (JAX's executables; the exported programs)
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


def max_bytes() -> int:
    """The bound of each store in bytes from ``MARV_CACHE_MAX_MB`` (default
    :data:`DEFAULT_MAX_MB`); -1 for none (a negative value). A value that is not a number is
    the default (the cache never turns a typo into an error)."""
    raw = os.environ.get("MARV_CACHE_MAX_MB", "").strip()
    try:
        mb = float(raw) if raw else DEFAULT_MAX_MB
    except ValueError:
        mb = DEFAULT_MAX_MB
    return -1 if mb < 0 else int(mb * 2**20)


def _jax_max_size() -> int:
    """``jax_compilation_cache_max_size`` for :func:`max_bytes`: JAX's eviction needs the
    ``filelock`` package (a dependency); without it, no bound rather than an error."""
    limit = max_bytes()
    if limit < 0:
        return -1
    try:
        import filelock  # noqa: F401
    except ImportError:  # pragma: no cover — filelock is a dependency
        return -1
    return max(limit, 1)  # 0 would switch JAX's cache off


class Recent(collections.OrderedDict):
    """A mapping that keeps its ``maxsize`` most recently used entries (``get`` and ``put``
    count as a use). It holds a process's compiled kernels: each executable keeps its code in
    memory maps of its own (≈ 500 for a one-flight program, 1 000–2 000 for a campaign's kernel,
    counted in /proc/PID/maps), and Linux allows 65 530 a process (``vm.max_map_count``). A
    process that kept every kernel it compiled — a notebook running one campaign after another,
    the test suite — ran out of them, and XLA then failed to load its next program from the
    persistent cache and crashed in the C++ unwinder (a segmentation fault). A dropped kernel
    is only a later load from that cache."""

    def __init__(self, maxsize: int):
        super().__init__()
        self.maxsize = maxsize

    def get(self, key, default=None):
        if key not in self:
            return default
        self.move_to_end(key)
        return self[key]

    def put(self, key, value) -> None:
        self[key] = value
        self.move_to_end(key)
        while len(self) > self.maxsize:
            self.popitem(last=False)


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
    jax.config.update("jax_compilation_cache_max_size", _jax_max_size())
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


# --- exported programs (jax.export) --------------------------------------------------------------

EXPORT_FORMAT = "marv_jax.export/1"
EXPORT_DIR = "marv_export"


def tree_hash(root: str | Path) -> str:
    """sha256 (hex) of every ``*.py`` file under ``root`` (subfolders too), each by its path
    relative to ``root`` and its bytes, in sorted order."""
    root = Path(root)
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode() + b"\0")
        h.update(path.read_bytes() + b"\0")
    return h.hexdigest()


@functools.lru_cache(maxsize=1)
def source_hash() -> str:
    """:func:`tree_hash` of the whole ``marv_jax`` package folder, every subpackage included
    (once per process, ≈ 2 ms). An edit anywhere in the package — the model, the kernel, a
    helper — changes it, so an exported program traced from other source is never loaded
    (conservative: an edited docstring invalidates too)."""
    import marv_jax

    return tree_hash(Path(marv_jax.__file__).resolve().parent)


# Modules whose code is not walked by :func:`code_hash`: the standard library and the
# libraries the trace calls into (their versions are in the key, or they do not trace).
LIBRARY_ROOTS = frozenset(sys.stdlib_module_names) | {
    "builtins", "jax", "jaxlib", "numpy", "scipy", "ml_dtypes", "opt_einsum", "pandas",
    "pydantic", "pydantic_core", "typing_extensions", "yaml", "pyarrow"}
_WRAPPED = ("__wrapped__", "fun", "jvp", "fwd", "bwd")  # jit / custom_jvp / custom_vjp wrappers


def _library(module: str | None) -> bool:
    return (module or "").split(".")[0] in LIBRARY_ROOTS


def _code_names(code) -> set[str]:
    """Every global or attribute name a code object and the code nested in it refer to."""
    names = set(code.co_names)
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            names |= _code_names(const)
    return names


class _CodeHasher:
    """sha256 over the code a function can reach by name (see :func:`code_hash`)."""

    MAX_DEPTH = 60

    def __init__(self):
        self.h = hashlib.sha256()
        self.seen: dict[int, int] = {}
        self.keep: list = []  # objects hashed: alive, so that their ids stay unique

    def put(self, *parts) -> None:
        for part in parts:
            self.h.update(str(part).encode() + b"\0")

    def feed(self, obj, depth: int = 0) -> None:  # noqa: C901, PLR0912 — one case per kind
        if depth > self.MAX_DEPTH:
            self.put("deep", type(obj).__qualname__)
            return
        if obj is None or isinstance(obj, (bool, int, float, complex, str, bytes)):
            self.put(type(obj).__name__, repr(obj))
            return
        if isinstance(obj, enum.Enum):
            self.put("enum", type(obj).__qualname__, obj.name, repr(obj.value))
            return
        if id(obj) in self.seen:
            self.put("seen", self.seen[id(obj)])
            return
        self.seen[id(obj)] = len(self.seen)
        self.keep.append(obj)
        d = depth + 1
        if isinstance(obj, (tuple, list)):
            self.put(type(obj).__name__, len(obj))
            for item in obj:
                self.feed(item, d)
        elif isinstance(obj, (set, frozenset)):
            self.put("set", sorted(repr(x) for x in obj))
        elif isinstance(obj, dict):
            self.put("dict", len(obj))
            for key in sorted(obj, key=repr):
                self.feed(key, d)
                self.feed(obj[key], d)
        elif isinstance(obj, types.ModuleType):
            self.put("module", obj.__name__)
        elif isinstance(obj, types.FunctionType):
            self.function(obj, d)
        elif isinstance(obj, types.CodeType):
            self.code(obj, d)
        elif isinstance(obj, types.MethodType):
            self.put("method", type(obj.__self__).__qualname__)
            self.feed(obj.__func__, d)
        elif isinstance(obj, functools.partial):
            self.put("partial")
            self.feed(obj.func, d)
            self.feed(obj.args, d)
            self.feed(obj.keywords, d)
        elif isinstance(obj, (staticmethod, classmethod)):
            self.feed(obj.__func__, d)
        elif isinstance(obj, property):
            self.put("property")
            for f in (obj.fget, obj.fset):
                self.feed(f, d)
        elif isinstance(obj, type):
            self.put("class", obj.__module__, obj.__qualname__)
            if not _library(obj.__module__):
                for key, value in sorted(vars(obj).items()):
                    if key not in ("__dict__", "__weakref__", "__doc__", "__module__"):
                        self.put(key)
                        self.feed(value, d)
        elif type(obj).__module__ == "numpy" or hasattr(obj, "__array_interface__"):
            import numpy as np

            a = np.asarray(obj)
            self.put("array", a.dtype.str, a.shape)
            self.h.update(a.tobytes() if a.dtype != object else repr(a.tolist()).encode())
        else:
            self.put("object", type(obj).__module__, type(obj).__qualname__)
            for attr in _WRAPPED:  # jax.jit, custom_jvp, functools.wraps: the Python inside
                inner = getattr(obj, attr, None)
                if callable(inner):
                    self.feed(inner, d)
            if not _library(type(obj).__module__):
                # an instance of our own (or a plug-in's) class: its class too, methods and
                # all (the built-in autopilots are instances in a registry: model.autopilot)
                self.feed(type(obj), d)
                fields = getattr(obj, "__dict__", None)
                if isinstance(fields, dict):
                    self.feed(fields, d)

    def code(self, code, depth: int) -> None:
        self.put("code", code.co_name, code.co_argcount, code.co_kwonlyargcount,
                 code.co_names, code.co_varnames, code.co_freevars)
        self.h.update(code.co_code)
        for const in code.co_consts:
            self.feed(const, depth)

    def function(self, fn, depth: int) -> None:
        self.put("function", fn.__module__, fn.__qualname__)
        if _library(fn.__module__):
            return
        self.code(fn.__code__, depth)
        self.feed(fn.__defaults__, depth)
        self.feed(fn.__kwdefaults__, depth)
        for cell in fn.__closure__ or ():
            try:
                self.feed(cell.cell_contents, depth)
            except ValueError:  # an empty cell
                self.put("empty cell")
        names = sorted(_code_names(fn.__code__))
        g = fn.__globals__
        for name in names:
            if name not in g:
                continue
            value = g[name]
            self.put("global", name)
            self.feed(value, depth)
            if isinstance(value, types.ModuleType) and not _library(value.__name__):
                for attr in names:  # module.attr: the attributes this code may read
                    if attr in vars(value):
                        self.put("attr", value.__name__, attr)
                        self.feed(vars(value)[attr], depth)


def code_hash(*roots) -> str:
    """sha256 (hex) of the Python code the functions ``roots`` can reach by name: each
    function's bytecode, constants, defaults and closure, and — recursively — every global it
    names (a function, a class and its methods, a constant, an array's bytes) and every
    attribute it names on a module it names (``tlc.tlc_command_m``), as they are *now* in
    memory, not on disk. So a law patched in from outside the package (a monkeypatched
    function in a notebook, a plug-in, an edited constant) changes the hash, and a kernel
    traced before it is neither loaded from the export cache nor reused in the process.
    The standard library and the libraries in :data:`LIBRARY_ROOTS` are not walked (JAX's
    version is in the key). ≈ 10–30 ms for the model (measured in tests/engine/test_export.py).

    An object reached by name that is an instance of a class outside the libraries is fed
    with its class (its methods) and its fields. Not seen: code reached only through an
    object's attribute at run time (``obj.method`` where the object itself is not reached by
    name: a plug-in autopilot, a static field of the parameters — ``kernel.traced_code_hash``
    adds those), code found with ``getattr`` by a computed name, and patches inside the
    libraries. Why not the traced program itself
    (its jaxpr or StableHLO text): that needs the trace, ≈ 2–4 s a kernel, which is what the
    export cache exists to skip."""
    hasher = _CodeHasher()
    for root in roots:
        hasher.feed(root)
    return hasher.h.hexdigest()


def export_key(description, code: str = "") -> str:
    """The key text of an exported program: ``repr`` of (format, :func:`source_hash`, jax and
    jaxlib versions, ``description``, ``code``). ``description`` (plain data whose ``repr`` is
    exact: str, int, float, tuples) is everything else static that determines the traced
    program, ``code`` the :func:`code_hash` of the traced functions — the caller's."""
    import jax
    import jaxlib

    return repr((EXPORT_FORMAT, source_hash(), jax.__version__, jaxlib.__version__,
                 description, code))


def trace_flags(x64: bool | None = None) -> tuple:
    """The JAX flags that change a trace, for an export key's description: 64-bit types
    (``x64``, default JAX's own: a float32 plant's kernel traces with them off), threefry's
    partitioning, the default matmul precision, the dtype promotion."""
    import jax

    return (bool(jax.config.jax_enable_x64) if x64 is None else bool(x64),
            bool(jax.config.jax_threefry_partitionable),
            str(jax.config.jax_default_matmul_precision),
            str(jax.config.jax_numpy_dtype_promotion))


def _export_path(key: str) -> Path | None:
    if _STATE["dir"] is None:
        return None
    return _STATE["dir"] / EXPORT_DIR / (hashlib.sha256(key.encode()).hexdigest() + ".bin")


def export_available() -> str | None:
    """None when exported programs can be used here, else why not (a sentence)."""
    if _STATE["dir"] is None:
        return "the cache is off"
    try:
        import flatbuffers  # noqa: F401  (jax.export's serialisation needs it)
    except ImportError:
        return "the flatbuffers package is not installed (jax.export serialisation needs it)"
    return None


def has_export(key: str) -> bool:
    """Whether an entry for ``key`` exists (a hint: :func:`load_export` still checks it)."""
    path = _export_path(key)
    return path is not None and path.exists()


def load_export(key: str):
    """(``jax.export.Exported``, output treedef) stored under ``key``, or None: no entry, an
    unreadable one, or one whose recorded key text differs from ``key`` (never a stale one)."""
    path = _export_path(key)
    if path is None or not path.exists():
        return None
    try:
        import jax

        with open(path, "rb") as f:
            entry = pickle.load(f)  # noqa: S301 — our own cache folder, like JAX's executables
        if not isinstance(entry, dict) or entry.get("key") != key:
            return None
        loaded = jax.export.deserialize(bytearray(entry["exported"])), entry["out_tree"]
        with contextlib.suppress(OSError):
            os.utime(path)  # used: the last out in evict_exports
        return loaded
    except Exception:  # noqa: BLE001 — a corrupt or foreign entry is a miss, never an error
        return None


def save_export(key: str, exported, out_tree) -> bool:
    """Store ``exported`` (a ``jax.export.Exported``) and the output treedef of the kernel that
    wraps it under ``key``, atomically (a temporary file renamed). Returns whether it wrote."""
    path = _export_path(key)
    if path is None:
        return False
    try:
        blob = pickle.dumps({"key": key, "exported": bytes(exported.serialize()),
                             "out_tree": out_tree}, protocol=pickle.HIGHEST_PROTOCOL)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp{os.getpid()}.{threading.get_ident()}")
        tmp.write_bytes(blob)
        os.replace(tmp, path)
        evict_exports(path.parent, max_bytes(), keep=path)
        return True
    except Exception:  # noqa: BLE001 — an unwritable cache is no cache
        return False


def exported_program(key: str, flat_fn, flat_abstract: tuple, in_shardings=None):
    """A program of flat array arguments through ``jax.export``: the one stored under ``key``
    (:func:`load_export`: no trace), else ``flat_fn`` traced, exported and stored
    (:func:`save_export`). ``flat_fn(*leaves)`` returns a pytree; ``flat_abstract`` is the
    arguments' abstract values (``jax.ShapeDtypeStruct``), ``in_shardings`` their shardings
    (a tuple) or None. Either way the program compiled is the exported one
    (``jit(exported.call)``, a hit in JAX's persistent cache from the second process on), so a
    cold and a warm run run the same executable. Returns (the compiled ``f(*leaves)`` → the
    flat outputs, the output treedef, 'hit' | 'miss'). The caller's ``key``
    (:func:`export_key`) covers everything static the trace depends on; values closed over by
    ``flat_fn`` are constants of the program, so they belong in the key or, better, in the
    arguments."""
    import jax

    stored = load_export(key)
    if stored is not None:
        exported, out_tree = stored
        state = "hit"
    else:
        box = []

        def flat(*leaves):
            out, tree = jax.tree_util.tree_flatten(flat_fn(*leaves))
            box.append(tree)
            return out

        jitted = jax.jit(flat) if in_shardings is None else jax.jit(flat,
                                                                   in_shardings=in_shardings)
        exported = jax.export.export(jitted)(*flat_abstract)
        out_tree = box[-1]
        save_export(key, exported, out_tree)
        state = "miss"
    call = (jax.jit(exported.call) if in_shardings is None
            else jax.jit(exported.call, in_shardings=in_shardings))
    return call.lower(*flat_abstract).compile(), out_tree, state


def stored_program(key, flat_fn, flat_abstract: tuple):
    """A study's program of flat array arguments (a gradient study's, FORM's) through the
    persistent cache: (the compiled ``f(*leaves)`` → its flat outputs, the output treedef,
    state). Configures the cache (:func:`ensure_configured`); where exported programs can be
    used, :func:`exported_program` under ``key()`` (a callable: the key is computed only then)
    and state 'hit' or 'miss'; else, or where the program cannot be exported, ``flat_fn``
    traced and compiled by ``jax.jit`` (its executable still a hit in JAX's own cache) and
    state 'off' (the cache is off) or 'fallback: why'."""
    import jax

    ensure_configured()
    why = export_available()
    if why is None:
        try:
            return exported_program(key(), flat_fn, flat_abstract)
        except Exception as exc:  # noqa: BLE001 — a program that cannot be exported is traced
            why = f"{type(exc).__name__}: {' '.join(str(exc).split())[:200]}"
    box = []

    def flat(*leaves):
        out, tree = jax.tree_util.tree_flatten(flat_fn(*leaves))
        box.append(tree)
        return out

    compiled = jax.jit(flat).lower(*flat_abstract).compile()
    return compiled, box[-1], "off" if current_dir() is None else f"fallback: {why}"


def evict_exports(folder: str | Path, limit: int, keep: Path | None = None) -> list[Path]:
    """Delete the least recently used exported programs (``*.bin`` in ``folder``, oldest
    modification time first: :func:`load_export` touches an entry it loads) until their total
    size is at most ``limit`` bytes (-1: no bound); ``keep`` (the entry just written) is never
    deleted. Returns the deleted paths. Races with another process are harmless: a file gone
    already is skipped, and a deleted entry is only a later miss."""
    if limit < 0:
        return []
    entries = []
    for path in Path(folder).glob("*.bin"):
        try:
            st = path.stat()
        except OSError:
            continue
        entries.append((st.st_mtime, st.st_size, path))
    total = sum(size for _, size, _ in entries)
    deleted = []
    for _, size, path in sorted(entries, key=lambda e: (e[0], e[2].name)):
        if total <= limit:
            break
        if keep is not None and path == keep:
            continue
        try:
            path.unlink()
        except OSError:
            continue
        total -= size
        deleted.append(path)
    return deleted
