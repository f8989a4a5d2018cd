"""``perch profile``: PNG and JSON output, config file, and clear errors on bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from perch.cli import main


def test_png_is_written(tmp_path, capsys):
    out = tmp_path / "profile.png"
    assert main(["profile", "--from", "0,0,1.5,0", "--to", "0,0.5,3,1.5708",
                 "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "duration 6.345 s" in capsys.readouterr().out


def test_json_is_the_profile_at_the_control_rate(capsys):
    assert main(["profile", "--from=-1,0,2,3.0", "--to", "1,0,2,-3.0", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    samples = data["samples"]
    assert set(samples[0]) == {"t", "x", "y", "z", "yaw", "vx", "vy", "vz", "wz"}
    t = np.array([s["t"] for s in samples])
    assert t[0] == 0.0 and t[-1] == pytest.approx(data["duration"])
    assert np.allclose(np.diff(t)[:-1], 0.05)  # default control rate 20 Hz
    # 2 m in x: 0.8 m/s, 0.4 m/s^2 -> 2 s ramp, 0.5 s cruise; yaw the short way (+0.28 rad).
    assert data["duration"] == pytest.approx(4.5)
    assert max(s["vx"] for s in samples) == pytest.approx(0.8)
    assert all(s["wz"] >= 0 for s in samples)
    end = samples[-1]
    assert (end["x"], end["y"], end["z"]) == pytest.approx((1.0, 0.0, 2.0))
    assert math.isclose(end["yaw"], -3.0, abs_tol=1e-9)


def test_config_file_changes_limits(tmp_path, capsys):
    cfg = tmp_path / "control.yaml"
    cfg.write_text("dt_s: 0.1\nx: {max_speed: 0.4, max_accel: 0.4}\n")
    assert main(["profile", "--from", "0,0,2,0", "--to", "2,0,2,0", "--json",
                 "--config", str(cfg)]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["duration"] == pytest.approx(6.0)  # 1 s ramps, 4 s cruise at 0.4 m/s
    assert data["samples"][1]["t"] == pytest.approx(0.1)


@pytest.mark.parametrize("argv, message", [
    (["--from", "0,0,1", "--to", "0,0,2,0", "--json"], "X,Y,Z,YAW"),
    (["--from", "0,0,a,0", "--to", "0,0,2,0", "--json"], "numbers"),
    (["--from", "0,0,nan,0", "--to", "0,0,2,0", "--json"], "finite"),
    (["--from", "0,0,1,0", "--to", "0,0,2,0"], "--out"),
    (["--from", "0,0,1,0", "--to", "0,0,2,0", "--out", "x.jpg"], ".png"),
])
def test_bad_arguments_give_a_clear_error(argv, message, capsys):
    assert main(["profile", *argv]) == 2
    assert message in capsys.readouterr().err


def test_bad_config_file_names_the_field(tmp_path, capsys):
    cfg = tmp_path / "c.json"
    cfg.write_text('{"yaw": {"max_speed": -1}}')
    assert main(["profile", "--from", "0,0,1,0", "--to", "0,0,2,0", "--json",
                 "--config", str(cfg)]) == 2
    assert "yaw.max_speed" in capsys.readouterr().err
    assert main(["profile", "--from", "0,0,1,0", "--to", "0,0,2,0", "--json",
                 "--config", str(tmp_path / "missing.yaml")]) == 2


def test_missing_required_argument_exits_non_zero():
    with pytest.raises(SystemExit) as exc:
        main(["profile", "--to", "0,0,2,0"])
    assert exc.value.code != 0


@pytest.mark.parametrize("to, message", [
    ("0,0,1e6,0", "beyond the 1000 m limit"),
    ("1e308,0,2,0", "beyond the 1000 m limit"),
    ("0,-1e8,2,0", "beyond the 1000 m limit"),
    ("0,0,2,1e9", "beyond the 1000 rad limit"),
])
def test_out_of_range_poses_are_refused_quickly_with_the_limit(to, message, capsys):
    assert main(["profile", "--from", "0,0,1.5,0", "--to", to, "--json"]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err


def test_sample_count_and_unplannable_limits_are_refused(tmp_path, capsys):
    fine = tmp_path / "fine.yaml"
    fine.write_text("dt_s: 0.00001\nestimate_timeout_s: 0.5\n")
    assert main(["profile", "--from", "0,0,1,0", "--to", "10,0,1,0", "--json",
                 "--config", str(fine)]) == 2
    assert "more than 200000 samples" in capsys.readouterr().err
    slow = tmp_path / "slow.yaml"  # 1000 m at 0.1 m/s: 10 000 s
    slow.write_text("x: {max_speed: 0.1, max_accel: 0.1}\n")
    assert main(["profile", "--from", "0,0,1,0", "--to", "1000,0,1,0", "--json",
                 "--config", str(slow)]) == 2
    assert "more than the 3600 s limit" in capsys.readouterr().err
    tiny = tmp_path / "tiny.yaml"  # valid (> 0) but no finite profile exists
    tiny.write_text("x: {max_speed: 1.0e-300, max_accel: 1.0e-300, max_setpoint: 1.0}\n")
    assert main(["profile", "--from", "0,0,1,0", "--to", "1,0,1,0", "--json",
                 "--config", str(tiny)]) == 2
    err = capsys.readouterr().err
    assert "cannot plan this move" in err and "too extreme" in err
