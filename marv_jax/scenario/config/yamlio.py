"""Reading YAML: bytes → UTF-8 text (any other encoding named), text → a mapping (duplicate keys
refused), and the command line's ``--set PATH=VALUE`` overrides applied to the raw mapping."""

from __future__ import annotations

import codecs
from pathlib import Path
from typing import Any

import yaml

from marv_jax.scenario.config.errors import ConfigError


class _UniqueKeyLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses a mapping with the same key twice (PyYAML keeps the
    last one silently)."""

    def construct_mapping(self, node, deep=False):
        seen: dict = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"key '{key}' appears twice (lines {seen[key]} and "
                    f"{key_node.start_mark.line + 1}): the second would silently win",
                    key_node.start_mark)
            seen[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=deep)


def decode_utf8(raw: bytes, source: str) -> str:
    """A file's bytes as UTF-8 text (a leading byte-order mark dropped); any other encoding is a
    ConfigError naming the file, the byte offset of the first byte that is not UTF-8, its line
    and the bytes there (a file saved as cp1252 or Latin-1: re-save it as UTF-8)."""
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise ConfigError(f"{source}: a UTF-16 file (byte-order mark at byte 0): save it as "
                          "UTF-8")
    bom = len(codecs.BOM_UTF8) if raw.startswith(codecs.BOM_UTF8) else 0
    try:
        return raw[bom:].decode("utf-8")
    except UnicodeDecodeError as exc:
        at = bom + exc.start  # the offset in the file, byte-order mark included
        line = raw.count(b"\n", 0, at) + 1
        bad = raw[at:at + 4].hex(" ")
        raise ConfigError(f"{source}: not UTF-8 at byte offset {at} (line {line}, bytes "
                          f"{bad}): save the file as UTF-8 (it looks like another encoding, "
                          "e.g. cp1252 or Latin-1)") from None


def read_yaml(path: str | Path) -> tuple[dict, str]:
    """Read a YAML mapping (safe loading, duplicate keys refused); ConfigError names the file on
    failure."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read file ({exc.strerror or exc})") from exc
    text = decode_utf8(raw, str(path))
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 (a SafeLoader)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from exc
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of sections")
    return data, text


def apply_overrides(data: dict, overrides: list[str], source: str = "--set") -> dict:
    """Apply ``PATH=VALUE`` overrides (VALUE parsed as YAML) to a raw config mapping (copied:
    ``data`` is left as it was). A number in PATH indexes a list (``dispersions.0.pct=50``);
    one past the end of the list, or a name where the file has a list, is a ConfigError
    naming the ``--set`` item."""
    data = dict(data)
    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"{source}: '{item}' is not PATH=VALUE")
        path, raw = item.split("=", 1)
        keys = path.strip().split(".")
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            raise ConfigError(f"{source}: key '{path}': bad value {raw!r}") from exc
        node: Any = data
        for depth, k in enumerate(keys):
            last = depth == len(keys) - 1
            if isinstance(node, list):
                where = ".".join(keys[:depth])
                if not k.isdigit():
                    raise ConfigError(f"{source} {item} (command line): '{where}' is a list: "
                                      f"give an entry's index (e.g. {where}.0.{keys[-1]})")
                if int(k) >= len(node):
                    raise ConfigError(f"{source} {item} (command line): '{where}' has "
                                      f"{len(node)} entries (0 … {len(node) - 1}): no entry {k}")
                k = int(k)
                child = None if last else node[k]
            else:
                child = None if last else node.get(k)
            if last:
                node[k] = value
                break
            child = (dict(child) if isinstance(child, dict) else list(child)
                     if isinstance(child, list) else {})
            node[k] = child
            node = child
    return data


def run_overrides(sets=(), samples: int | None = None, chunk_size: int | None = None) -> list:
    """The ``--set PATH=VALUE`` overrides of a run: ``sets``, then ``--samples`` and
    ``--chunk-size`` as the overrides they are (``samples=N``, ``chunk_size=K``)."""
    out = [str(s) for s in sets]
    if samples is not None:
        out.append(f"samples={samples}")
    if chunk_size is not None:
        out.append(f"chunk_size={chunk_size}")
    return out
