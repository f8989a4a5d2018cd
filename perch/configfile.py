"""Reading configuration mappings from YAML, TOML or JSON files.

One place for the file half of every perch config (control, mission, ...):
the config classes validate the mapping; this reads it and names the file in
every error.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

import yaml

__all__ = ["read_config_mapping"]


def read_config_mapping(path: str | Path, error: type[ValueError]) -> dict[str, Any]:
    """The top-level mapping of a ``.yaml``/``.yml``, ``.toml`` or ``.json`` file.

    An empty file is an empty mapping. Raises ``error`` naming the file on an
    unknown extension, a parse error or a top level that is not a mapping;
    ``OSError`` if the file cannot be read.
    """
    p = Path(path)
    text = p.read_text(encoding="utf-8")
    suffix = p.suffix.lower()
    try:
        if suffix in (".yaml", ".yml"):
            data = yaml.safe_load(text)
        elif suffix == ".toml":
            data = tomllib.loads(text)
        elif suffix == ".json":
            data = json.loads(text)
        else:
            raise error(f"{p}: unknown config format {suffix!r}; use .yaml, .yml, .toml or .json")
    except (yaml.YAMLError, tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise error(f"{p}: cannot parse: {exc}") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise error(f"{p}: expected a mapping at the top level, got {type(data).__name__}")
    return data
