"""perch is honest about dependencies: what it imports is declared; the adapter exports its own."""

from __future__ import annotations

import ast
import re
import sys
import tomllib
from pathlib import Path

import perch.autopilot.mavlink as adapter

ROOT = Path(__file__).resolve().parents[1]
#: Import name -> distribution name, where they differ.
DISTRIBUTION = {"cv2": "opencv-python-headless", "yaml": "pyyaml", "google": "protobuf",
                "mcap_protobuf": "mcap-protobuf-support",
                "foxglove_schemas_protobuf": "foxglove-schemas-protobuf"}


def _imported_top_level_modules() -> dict[str, set[str]]:
    found: dict[str, set[str]] = {}
    for path in (ROOT / "perch").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module] if isinstance(node, ast.ImportFrom) and node.level == 0
                     and node.module else [])
            for name in names:
                found.setdefault(name.split(".")[0], set()).add(str(path.relative_to(ROOT)))
    return found


def _declared() -> set[str]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    specs = list(project["dependencies"])
    for extra in project["optional-dependencies"].values():
        specs.extend(extra)
    return {re.split(r"[<>=!~\[ ;]", s, maxsplit=1)[0].lower() for s in specs}


def test_every_third_party_module_perch_imports_is_declared() -> None:
    declared = _declared()
    missing = {name: sorted(files) for name, files in _imported_top_level_modules().items()
               if name not in sys.stdlib_module_names and name != "perch"
               and DISTRIBUTION.get(name, name).lower() not in declared}
    assert not missing, f"imported but not declared in pyproject.toml: {missing}"


def test_starlette_is_reached_through_fastapi_only() -> None:
    assert "starlette" not in _imported_top_level_modules()


def test_the_mavlink_adapter_does_not_re_export_pymavlink() -> None:
    assert "mavutil" not in adapter.__all__
    assert all(getattr(adapter, name).__module__.startswith("perch") for name in adapter.__all__
               if hasattr(getattr(adapter, name), "__module__"))
