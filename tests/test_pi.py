"""Discrete PI: explicit dt, sign, saturation, anti-windup, closed loop on an integrator plant."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from perch.control import DiscretePI


def test_step_is_eq5_with_explicit_dt():
    pi = DiscretePI(kp=[0.4, 0.5], ki=[0.14, 0.28], dt_s=0.05, output_limit=10.0, n=2)
    out = pi.step([1.0, -2.0], feedforward=[0.1, 0.0])
    # c = e dt; u = ff + kp e + ki c
    assert pi.integral == pytest.approx([0.05, -0.1])
    assert out.output == pytest.approx([0.1 + 0.4 + 0.14 * 0.05, -1.0 - 0.28 * 0.1])
    assert out.p_term == pytest.approx([0.4, -1.0])
    out = pi.step([1.0, -2.0])
    assert pi.integral == pytest.approx([0.1, -0.2])


def test_positive_error_gives_positive_output():
    pi = DiscretePI(kp=0.4, ki=0.14, dt_s=0.05, output_limit=1.0, n=4)
    out = pi.step([0.3, 0.2, 0.1, 0.05])
    assert np.all(out.output > 0)
    pi.reset()
    assert np.all(pi.step([-0.3, -0.2, -0.1, -0.05]).output < 0)


def test_integral_time_scaling_is_rate_independent():
    # The same error for the same time gives the same integral at any dt_s.
    outs = []
    for dt in (0.01, 0.05, 1 / 14):
        pi = DiscretePI(kp=0.0, ki=0.14, dt_s=dt, output_limit=10.0, n=1)
        steps = round(2.0 / dt)
        for _ in range(steps):
            u = pi.step([0.5]).output[0]
        outs.append(u / (steps * dt))
    assert outs == pytest.approx([0.14 * 0.5] * 3)


def test_saturation_and_anti_windup():
    pi = DiscretePI(kp=1.0, ki=1.0, dt_s=0.1, output_limit=0.5, integral_limit=0.3, n=1)
    for _ in range(200):
        out = pi.step([2.0])
    assert out.output[0] == pytest.approx(0.5)
    assert out.saturated[0]
    # Conditional integration: the integral never grew while saturated.
    assert pi.integral[0] == pytest.approx(0.0)
    # Clamp: without saturation the integral term stops at integral_limit.
    pi = DiscretePI(kp=0.0, ki=1.0, dt_s=0.1, output_limit=5.0, integral_limit=0.3, n=1)
    for _ in range(100):
        pi.step([1.0])
    assert pi.i_term[0] == pytest.approx(0.3)
    # Recovery is immediate once the error changes sign.
    assert pi.step([-0.1]).output[0] < 0.3


def test_bad_parameters_refused():
    with pytest.raises(ValueError, match="dt_s"):
        DiscretePI(kp=1.0, ki=0.0, dt_s=0.0, output_limit=1.0)
    with pytest.raises(ValueError, match="kp"):
        DiscretePI(kp=-1.0, ki=0.0, dt_s=0.1, output_limit=1.0)
    with pytest.raises(ValueError, match="output_limit"):
        DiscretePI(kp=1.0, ki=0.0, dt_s=0.1, output_limit=0.0)
    pi = DiscretePI(kp=1.0, ki=0.0, dt_s=0.1, output_limit=1.0)
    with pytest.raises(ValueError, match="finite"):
        pi.step([float("nan")])


def _run_integrator_plant(ki: float, steps: int = 1600, delay_steps: int = 3,
                          disturbance: float = 0.3) -> np.ndarray:
    """x' = u(t - delay) + d; the PI drives x to the reference 1.0; returns the error history."""
    dt = 0.05
    pi = DiscretePI(kp=0.4, ki=ki, dt_s=dt, output_limit=2.0, n=1)
    pipe: deque[float] = deque([0.0] * delay_steps)
    x, errors = 0.0, []
    for _ in range(steps):
        e = 1.0 - x
        errors.append(e)
        pipe.append(float(pi.step([e]).output[0]))
        x += (pipe.popleft() + disturbance) * dt
    return np.array(errors)


def test_closed_loop_integral_action_removes_constant_disturbance():
    with_i = _run_integrator_plant(ki=0.14)
    without_i = _run_integrator_plant(ki=0.0)
    # P only: the disturbance leaves e = -d / kp = -0.75 m for ever.
    assert without_i[-1] == pytest.approx(-0.3 / 0.4, abs=1e-3)
    # PI: the error converges to zero.
    assert np.max(np.abs(with_i[-200:])) < 0.01


def test_set_gains_keeps_the_integral_term() -> None:
    pi = DiscretePI(kp=[0.4, 0.4], ki=[0.14, 0.0], dt_s=0.05, output_limit=2.0)
    for _ in range(20):
        pi.step([0.5, 0.5])
    before = pi.i_term
    pi.set_gains([1.0, 1.0], [0.5, 0.5])
    assert np.allclose(pi.kp, [1.0, 1.0]) and np.allclose(pi.ki, [0.5, 0.5])
    assert np.isclose(pi.i_term[0], before[0])  # what it learned does not jump
    assert np.isclose(pi.integral[1], 0.5)  # ki was 0: the accumulated error is kept
    with pytest.raises(ValueError, match="kp"):
        pi.set_gains([-1.0, 0.0], [0.0, 0.0])


def test_measured_step_is_integrated_bounded_and_nominal_within_tolerance():
    from perch.control.pi import MAX_STEP_FACTOR

    pi = DiscretePI(kp=0.0, ki=1.0, dt_s=0.05, output_limit=10.0, n=1)
    pi.step([1.0], elapsed_s=0.10)  # a loop that ran at half its rate
    assert pi.integral[0] == pytest.approx(0.10)
    pi.reset()
    pi.step([1.0], elapsed_s=60.0)  # a stall integrates at most MAX_STEP_FACTOR * dt_s
    assert pi.integral[0] == pytest.approx(MAX_STEP_FACTOR * 0.05)
    pi.reset()
    pi.step([1.0], elapsed_s=0.0)
    assert pi.integral[0] == 0.0
    # Within 1e-9 s of dt_s: exactly dt_s, bit for bit as without elapsed_s.
    nominal = DiscretePI(kp=0.4, ki=0.3, dt_s=0.05, output_limit=10.0, n=1)
    noisy = DiscretePI(kp=0.4, ki=0.3, dt_s=0.05, output_limit=10.0, n=1)
    for k in range(1, 50):
        e = [np.sin(k)]
        a = nominal.step(e)
        b = noisy.step(e, elapsed_s=k * 0.05 - (k - 1) * 0.05)  # 0.05 +- rounding
        assert a.output[0] == b.output[0]
    assert nominal.integral[0] == noisy.integral[0]
    for bad in (-0.01, float("nan")):
        with pytest.raises(ValueError, match="elapsed_s"):
            pi.step([1.0], elapsed_s=bad)
