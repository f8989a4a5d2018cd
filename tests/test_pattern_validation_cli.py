"""``perch pattern`` and ``perch estimate --pattern`` refuse undetectable patterns (exit 2)."""

from __future__ import annotations

import pytest

from perch.cli import main

BAD = {
    "touching.yaml": ("markers:\n  - {id: 1, side_m: 0.1, x_m: 0, y_m: 0}\n"
                      "  - {id: 2, side_m: 0.1, x_m: 0.1, y_m: 0}\n", "0.00 mm apart"),
    "tiny.yaml": ("markers:\n  - {id: 1, side_m: 0.00001, x_m: 0, y_m: 0}\n", "under the 10 mm"),
    "millimetres.csv": ("id,side_m,x_m,y_m\n55,60,-61.75,61.75\n", "beyond the 2 m"),
}


@pytest.mark.parametrize("name", list(BAD))
def test_pattern_command_refuses_with_exit_2(tmp_path, capsys, name):
    text, message = BAD[name]
    path = tmp_path / name
    path.write_text(text)
    assert main(["pattern", "--out", str(tmp_path / "sheet"), "--pattern", str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and message in err and err.count("\n") == 1
    assert not (tmp_path / "sheet.pdf").exists()


@pytest.mark.parametrize("name", list(BAD))
def test_estimate_command_refuses_with_exit_2(tmp_path, capsys, name):
    text, message = BAD[name]
    path = tmp_path / name
    path.write_text(text)
    image = tmp_path / "frame.png"
    image.write_bytes(b"")  # never read: the pattern is refused first
    assert main(["estimate", str(image), "--pattern", str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and message in err
