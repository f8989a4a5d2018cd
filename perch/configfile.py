"""Reading configuration mappings from YAML, TOML or JSON files.

One place for the file half of every perch config (control, mission,
scenarios, patterns, ...): the config classes validate the mapping; this reads
it and names the file in every error.

YAML is read with :func:`load_yaml`, PyYAML's safe loader with two changes:

- numbers in exponent form are numbers as in YAML 1.2 (``1e9``, ``1E-3``,
  ``-2.5e+3``, ``.5e1``), where YAML 1.1 (PyYAML) reads ``1e9`` as the text
  ``'1e9'`` (it wants a dot and a signed exponent, ``1.0e+9``);
- a key given twice in one mapping is an error naming the key and both lines
  (YAML 1.1 keeps the last silently). Keys merged with ``<<`` may be
  overridden, as YAML intends.

JSON refuses duplicate keys too (:func:`load_json`); TOML does already. A file
that is not UTF-8 text, or larger than :data:`MAX_CONFIG_BYTES`, is refused
naming the file (:func:`read_text`).
"""

from __future__ import annotations

import json
import re
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import yaml

from perch.errors import ConfigError

__all__ = [
    "MAX_CONFIG_BYTES",
    "DuplicateKeyError",
    "load_config",
    "load_json",
    "load_yaml",
    "read_config_mapping",
    "read_text",
]

#: Largest config, scenario, pattern or commands file read (bytes): text a person
#: writes (the shipped scenarios are under 3 kB; 1 MiB holds ~14 000 scheduled
#: commands). PyYAML builds a node per scalar, so a larger file would cost
#: seconds and hundreds of MB before any validation could refuse it.
MAX_CONFIG_BYTES = 1 << 20

#: YAML 1.2 core-schema floats that YAML 1.1 leaves as text: an exponent whose sign
#: is optional, with or without a fraction (``1e9``, ``1E-3``, ``2.5e3``, ``.5e1``).
#: Floats with a dot and no exponent (``.5``, ``1.``) are floats in YAML 1.1 already.
_EXPONENT_FLOAT = re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$")


class DuplicateKeyError(ConfigError, yaml.YAMLError):
    """A mapping in a config file gives the same key twice; the message names it."""


#: libyaml's C parser when PyYAML was built with it (the wheels are): ~10x faster than the
#: pure-Python scanner, which dominates reading a long file (a 200 000-entry
#: commands file took 28 s); the constructor and resolver stay PyYAML's.
_SafeBase: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _Loader(_SafeBase):
    """SafeLoader with YAML 1.2 exponent floats and duplicate keys refused."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge" or not isinstance(
                    key_node, yaml.ScalarNode):
                continue
            key = self.construct_object(key_node, deep=False)
            line = key_node.start_mark.line + 1
            try:
                first = seen.get(key)
            except TypeError:  # pragma: no cover - an unhashable scalar cannot happen
                continue
            if first is not None:
                raise DuplicateKeyError(f"duplicate key {key!r} at line {line} "
                                        f"(first given at line {first})")
            seen[key] = line
        return super().construct_mapping(node, deep=deep)


_Loader.add_implicit_resolver("tag:yaml.org,2002:float", _EXPONENT_FLOAT,
                              list("-+0123456789."))


def load_yaml(text: str) -> Any:
    """Parse YAML ``text`` (safe: plain data only), as described in the module docstring.

    Raises ``yaml.YAMLError`` (:class:`DuplicateKeyError` for a repeated key).
    """
    return yaml.load(text, Loader=_Loader)  # a SafeLoader subclass: plain data only


def _pairs_without_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise DuplicateKeyError(f"duplicate key {key!r}")
        out[key] = value
    return out


def load_json(text: str) -> Any:
    """Parse JSON ``text``; a repeated key raises :class:`DuplicateKeyError`."""
    return json.loads(text, object_pairs_hook=_pairs_without_duplicates)


def read_text(path: str | Path, error: type[ValueError],
              max_bytes: int = MAX_CONFIG_BYTES) -> str:
    """The UTF-8 text of ``path``; ``error`` naming the file if it is larger than
    ``max_bytes`` or not UTF-8 (with the first bad byte's offset); ``OSError`` if
    it cannot be read."""
    p = Path(path)
    with p.open("rb") as f:
        data = f.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise error(f"{p}: larger than {max_bytes} bytes; a config file is text a person "
                    f"writes (perch.configfile.MAX_CONFIG_BYTES)")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{p}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset "
                    f"{exc.start}); save it as UTF-8") from None


def read_config_mapping(path: str | Path, error: type[ValueError]) -> dict[str, Any]:
    """The top-level mapping of a ``.yaml``/``.yml``, ``.toml`` or ``.json`` file.

    An empty file is an empty mapping. Raises ``error`` naming the file on an
    unknown extension, a file that is not UTF-8, a parse error, a duplicate key
    or a top level that is not a mapping; ``OSError`` if the file cannot be read.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in (".yaml", ".yml", ".toml", ".json"):
        raise error(f"{p}: unknown config format {suffix!r}; use .yaml, .yml, .toml or .json")
    text = read_text(p, error)
    try:
        if suffix == ".toml":
            data = tomllib.loads(text)
        elif suffix == ".json":
            data = load_json(text)
        else:
            data = load_yaml(text)
    except (yaml.YAMLError, tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise error(f"{p}: cannot parse: {exc}") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise error(f"{p}: expected a mapping at the top level, got {type(data).__name__}")
    return data


_Config = TypeVar("_Config")


def load_config(path: str | Path, from_dict: Callable[[dict[str, Any]], _Config],
                error: type[ValueError]) -> _Config:
    """A config object from a ``.yaml``/``.yml``, ``.toml`` or ``.json`` file: its top-level
    mapping (:func:`read_config_mapping`) given to ``from_dict`` (e.g.
    ``ControlConfig.from_dict``), which raises ``error`` on an unknown key or an
    impossible value.

    Raises ``error`` naming the file (``"<path>: <what from_dict said>"``) on a parse
    error, an unknown extension or key, or an impossible value; ``OSError`` if the file
    cannot be read.
    """
    p = Path(path)
    data = read_config_mapping(p, error)
    try:
        return from_dict(data)
    except error as exc:
        raise error(f"{p}: {exc}") from exc
