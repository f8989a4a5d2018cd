"""The package graph is one-way (docs/architecture.md): each unit of perch imports only
units earlier in LAYERS, never a later one, not even inside a function, under
TYPE_CHECKING or through ``importlib.import_module("perch.x")``; and nothing a real
flight uses loads the simulator."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

PERCH = Path(__file__).resolve().parents[1] / "perch"

#: perch's units (a top-level module or package under perch/), foundations first.
#: A unit may import a unit listed before it, never one after it (or an unlisted one).
#: ``perch`` is the package's own ``__init__`` (``from perch import __version__``).
LAYERS: tuple[str, ...] = (
    # foundations: plain data and checks, no pipeline stage
    "errors", "checks", "perch", "messages", "configfile", "geometry", "pattern", "camera",
    "pattern_design",
    # the pipeline's stages
    "vision", "control", "mission",
    # coordination of several UAVs and robots (plain functions, no adapter)
    "fleet",
    # adapters to the outside world (real vehicles, real cameras, logs)
    "autopilot", "sources", "logs",
    # the onboard loop shared by real flight and the simulator, the ground station
    "flight", "groundstation",
    # the simulator and every simulated stand-in, then what runs on it
    "sim", "evaluation",
    # the command line
    "commands", "cli", "__main__",
)
RANK = {unit: i for i, unit in enumerate(LAYERS)}


def _unit(module: str) -> str | None:
    """The perch unit a dotted module name belongs to (None: not perch's)."""
    parts = module.split(".")
    if parts[0] != "perch":
        return None
    return parts[1] if len(parts) > 1 else "perch"


def _module_name(path: Path, root: Path) -> str:
    rel = path.relative_to(root.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _literal_prefix(node: ast.expr) -> str | None:
    """The text of a string literal, or the literal start of an f-string."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    if isinstance(node, ast.JoinedStr) and node.values and isinstance(node.values[0],
                                                                        ast.Constant):
        return str(node.values[0].value)
    return None


def imported_modules(source: str, module: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, dotted name) of everything ``source`` (module ``module``) imports: import
    statements anywhere (functions, ``if TYPE_CHECKING``), relative ones resolved, and
    ``importlib.import_module(...)``/``__import__(...)`` calls with a literal name."""
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                if not is_package:
                    base = base[:-1]
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.append((node.lineno, target))
            # ``from perch import sim`` imports the unit perch.sim
            found += [(node.lineno, f"{target}.{alias.name}") for alias in node.names
                      if target == "perch"]
        elif isinstance(node, ast.Call) and node.args:
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
            if name in ("import_module", "__import__"):
                text = _literal_prefix(node.args[0])
                if text is not None:
                    found.append((node.lineno, text))
    return found


def units_of(root: Path = PERCH) -> set[str]:
    """The units in ``root``: its top-level modules and packages, ``perch`` for its
    ``__init__``."""
    found = {p.stem for p in root.glob("*.py")} | {
        p.name for p in root.iterdir() if (p / "__init__.py").exists()}
    return {"perch" if u == "__init__" else u for u in found}


def forbidden_imports(root: Path = PERCH, units: set[str] | None = None) -> list[str]:
    """Every import in ``root`` (whose units are ``units``, by default those found there)
    that goes against LAYERS, as ``file:line: a -> b (name)``, in file and line order."""
    units = units_of(root) if units is None else units
    bad: list[str] = []
    for path in sorted(root.rglob("*.py")):
        module = _module_name(path, root)
        unit = _unit(module)
        assert unit is not None
        for line, target in sorted(imported_modules(path.read_text(encoding="utf-8"), module,
                                                    path.name == "__init__.py")):
            other = _unit(target)
            if other is not None and other not in units:
                other = "perch"  # a name from perch/__init__.py (``from perch import __version__``)
            if other is None or other == unit:
                continue
            if unit not in RANK or other not in RANK or RANK[other] >= RANK[unit]:
                bad.append(f"{path.relative_to(root.parent)}:{line}: {unit} -> {other} "
                           f"({target})")
    return bad


def test_every_unit_of_perch_is_in_the_layers() -> None:
    assert units_of() == set(LAYERS)


def test_imports_follow_the_layers() -> None:
    assert forbidden_imports() == []


def test_the_walk_sees_imports_in_functions_and_import_module_strings(tmp_path: Path) -> None:
    pkg = tmp_path / "perch"
    (pkg / "flight").mkdir(parents=True)
    (pkg / "flight" / "__init__.py").write_text("")
    (pkg / "flight" / "a.py").write_text(
        "import importlib\n"
        "from typing import TYPE_CHECKING\n"
        "from perch.messages import Attitude\n"      # allowed: a foundation
        "from . import b\n"                           # same unit
        "if TYPE_CHECKING:\n"
        "    from perch.sim.runner import SimResult\n"
        "def f():\n"
        "    import perch.groundstation\n"
        "    from .. import sim\n"
        "    return importlib.import_module('perch.evaluation.bench')\n"
        "def g(name):\n"
        "    return importlib.import_module(f'perch.commands.{name}')\n")
    found = forbidden_imports(pkg, set(LAYERS))
    assert [f.split(": ", 1)[1] for f in found] == [
        "flight -> sim (perch.sim.runner)",
        "flight -> groundstation (perch.groundstation)",
        "flight -> sim (perch.sim)",
        "flight -> evaluation (perch.evaluation.bench)",
        "flight -> commands (perch.commands.)",
    ]


@pytest.mark.parametrize("package", ["perch.sources", "perch.flight", "perch.autopilot",
                                     "perch.groundstation", "perch.logs", "perch.mission"])
def test_what_a_real_flight_imports_does_not_load_the_simulator(package: str) -> None:
    code = (f"import sys, {package}\n"
            "print(sorted(m for m in sys.modules if m == 'perch.sim' "
            "or m.startswith('perch.sim.')))")
    env = {**os.environ, "PYTHONPATH": str(PERCH.parent)}  # this checkout's perch
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env=env)
    assert out.stdout.strip() == "[]", out.stdout
