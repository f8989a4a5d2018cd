"""One error root: every error perch raises on purpose is a PerchError (and still the
builtin it narrows), and ``perch``'s entry point turns one into exit status 2 and one
line ``perch <cmd>: <message>``."""

from __future__ import annotations

import argparse
import importlib
import inspect
import pkgutil
from pathlib import Path

import pytest

import perch
import perch.cli
from perch.configfile import load_config
from perch.errors import ConfigError, PerchError
from perch.sim.scenario import ScenarioError

#: Errors left outside the root, each with why.
OUTSIDE_THE_ROOT = {
    # a defect of perch (a transition its own table refuses), never bad input: it must not
    # be mapped to "exit 2, bad input" by the CLI's catch-all (perch.mission.guards)
    "perch.mission.guards.TransitionError",
}

#: The builtin each error narrowed before the root existed: ``except`` on it still works.
BUILTIN_OF = {
    "AutopilotError": RuntimeError, "SourceError": RuntimeError, "CameraError": ValueError,
    "PatternError": ValueError, "ControlConfigError": ValueError,
    "MissionConfigError": ValueError, "ScenarioError": ValueError, "CampaignError": ValueError,
    "CommandsFileError": ValueError, "DuplicateKeyError": ValueError,
    "MultirotorConfigError": ValueError, "WindConfigError": ValueError,
    "RobotConfigError": ValueError, "SegmentError": ValueError, "GroundError": ValueError,
    "FlyError": ValueError, "OutputError": ValueError, "ReplayError": ValueError,
    "MessageError": ValueError, "CommandError": ValueError,
    "FlightLogError": ValueError, "RenderError": ValueError, "VideoError": ValueError,
}


def _perch_errors() -> dict[str, type[Exception]]:
    found: dict[str, type[Exception]] = {}
    for info in pkgutil.walk_packages(perch.__path__, "perch."):
        if info.name == "perch.__main__":
            continue
        module = importlib.import_module(info.name)
        for name, obj in vars(module).items():
            # errors (not warnings, interrupts or a module's private signals)
            if (inspect.isclass(obj) and issubclass(obj, Exception)
                    and not issubclass(obj, Warning) and name.endswith("Error")
                    and obj.__module__ == info.name):
                found[f"{info.name}.{name}"] = obj
    return found


def test_every_perch_error_is_a_perch_error_and_keeps_its_builtin() -> None:
    errors = _perch_errors()
    assert set(BUILTIN_OF) <= {name.rsplit(".", 1)[1] for name in errors}
    outside = sorted(name for name, cls in errors.items() if not issubclass(cls, PerchError))
    assert outside == sorted(OUTSIDE_THE_ROOT)
    for name, cls in errors.items():
        builtin = BUILTIN_OF.get(name.rsplit(".", 1)[1])
        if builtin is not None:
            assert issubclass(cls, builtin), name


def _parser_raising(exc: BaseException) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="perch")
    sub = parser.add_subparsers(dest="command")

    def fail(args: argparse.Namespace) -> int:
        raise exc

    sub.add_parser("sim").set_defaults(func=fail)
    return parser


def test_cli_turns_an_uncaught_perch_error_into_exit_2_and_one_line(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    error = ScenarioError("bad.yaml: timeline[2].at_s must be >= 0.0, got -1\n  (line 7)")
    monkeypatch.setattr(perch.cli, "build_parser", lambda: _parser_raising(error))
    assert perch.cli.main(["sim"]) == 2
    err = capsys.readouterr().err
    assert err == "perch sim: bad.yaml: timeline[2].at_s must be >= 0.0, got -1; (line 7)\n"


def test_cli_leaves_a_bug_a_traceback(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(perch.cli, "build_parser", lambda: _parser_raising(ValueError("bug")))
    with pytest.raises(ValueError, match="bug"):
        perch.cli.main(["sim"])


class _Cfg:
    def __init__(self, data: dict[str, object]) -> None:
        if set(data) - {"rate_hz"}:
            raise ConfigError(f"unknown key(s) {sorted(set(data) - {'rate_hz'})}")
        self.rate_hz = data.get("rate_hz", 1.0)


def test_load_config_names_the_file(tmp_path: Path) -> None:
    good = tmp_path / "good.yaml"
    good.write_text("rate_hz: 5\n", encoding="utf-8")
    assert load_config(good, _Cfg, ConfigError).rate_hz == 5
    bad = tmp_path / "bad.toml"
    bad.write_text("rate = 5\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"bad\.toml: unknown key\(s\) \['rate'\]"):
        load_config(bad, _Cfg, ConfigError)
