"""Which scenario ``perch sim --scenario NAME`` flies, and ``perch sim --list``."""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest

from perch.cli import main
from perch.sim.scenario import (
    ScenarioError,
    ScenarioWarning,
    format_scenario_list,
    list_scenarios,
    load_scenario,
)

SCENARIO = "name: mine\nduration_s: 5\ntimeline: [{at_s: 0.5, command: land}]\n"


def test_a_run_folder_named_like_a_shipped_scenario_does_not_hide_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "paper").mkdir()  # what `perch sim --out paper` leaves behind
    (tmp_path / "paper" / "log.csv").write_text("t_s\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a folder is not a candidate: nothing to say
        scenario = load_scenario("paper")
    assert scenario.name == "paper" and scenario.source == "scenario 'paper'"


def test_a_campaign_finds_the_shipped_scenario_beside_a_folder_of_its_name(tmp_path,
                                                                           monkeypatch):
    """perch campaign looks scenarios up as perch sim does (it had its own copy of the
    old lookup, which took a `paper/` run folder for a missing scenario file)."""
    from perch.evaluation.campaign import load_scenario_data

    monkeypatch.chdir(tmp_path)
    (tmp_path / "paper").mkdir()
    data, source = load_scenario_data("paper")
    assert source == "scenario 'paper'" and data["name"] == "paper"

def test_the_cli_takes_the_shipped_scenario_beside_a_folder_of_its_name(tmp_path, monkeypatch,
                                                                        capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "smoke").mkdir()
    # the scenario is found, so the next check speaks (a bad seed: nothing is flown)
    assert main(["sim", "--scenario", "smoke", "--seed", "-1"]) == 2
    assert capsys.readouterr().err.strip() == "perch sim: --seed must be >= 0, got -1"


@pytest.mark.parametrize("file_name", ["paper.yaml", "paper"])
def test_a_file_that_could_be_meant_is_named_and_the_shipped_one_taken(tmp_path, monkeypatch,
                                                                       file_name):
    monkeypatch.chdir(tmp_path)
    (tmp_path / file_name).write_text(SCENARIO)
    with pytest.warns(ScenarioWarning) as record:
        scenario = load_scenario("paper")
    assert scenario.name == "paper"
    message = str(record[0].message)
    assert f"took the shipped scenario 'paper', not the file {file_name}" in message
    assert "./paper.yaml" in message  # how to ask for the file instead


def test_a_file_given_by_its_name_is_the_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("paper.yaml").write_text(SCENARIO)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert load_scenario("paper.yaml").name == "mine"


@pytest.mark.parametrize(("setup", "name", "match"), [
    ("folder", "runs", r"runs: is a folder, not a scenario file .*paper"),
    ("none", "missing.yaml", r"missing\.yaml: no such scenario file"),
    ("file", "notes.txt", r"notes\.txt: unknown scenario format '\.txt'"),
    ("none", "nope", r"unknown scenario 'nope': not a file"),
])
def test_names_that_are_no_scenario_are_refused_by_name(tmp_path, monkeypatch, setup, name,
                                                        match):
    monkeypatch.chdir(tmp_path)
    if setup == "folder":
        Path(name).mkdir()
    elif setup == "file":
        Path(name).write_text(SCENARIO)
    with pytest.raises(ScenarioError, match=match):
        load_scenario(name)


def test_list_prints_every_description_whole_and_wrapped(capsys):
    width = 60
    text = format_scenario_list(width)
    lines = text.splitlines()
    assert all(len(line) <= width for line in lines)
    indent = max(len(name) for name, _ in list_scenarios()) + 2
    for name, description in list_scenarios():
        # each paragraph starts with the name, continues indented, and holds every word
        start = next(i for i, line in enumerate(lines) if line.startswith(name + " "))
        end = start + 1
        while end < len(lines) and lines[end].startswith(" " * indent):
            end += 1
        words = " ".join(line[indent:] for line in lines[start:end]).split()
        assert words == description.split(), name
    land_pa = dict(list_scenarios())["land-pa"]
    assert land_pa.endswith("The base of the landing campaign.")  # past the YAML line break


def test_the_cli_list_is_wrapped_to_the_terminal(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "72")
    assert main(["sim", "--list"]) == 0
    out = capsys.readouterr().out
    assert out == format_scenario_list(72) + "\n"
    assert "approach p_a = (0, 0, 1.5 m, 0), then land; 2 m/s" in " ".join(out.split())


def test_a_narrow_terminal_still_gets_readable_lines():
    first = format_scenario_list(10).splitlines()[0]
    assert first.startswith("empty") and len(first) > 30
