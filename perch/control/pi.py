"""Discrete PI controllers with an explicit time step, anti-windup and saturation (eq. 5, 6).

One :class:`DiscretePI` runs ``n`` decoupled axes. Per step, with the error
``e(k)`` (desired minus measured, so a positive error asks for a positive
output) and a feed-forward ``ff(k)``::

    c(k)   = c(k-1) + e(k) * h(k)                    # explicit step (eq. 6 erratum)
    u(k)   = ff(k) + kp * e(k) + ki * c(k)           # eq. 5
    out(k) = clip(u(k), center(k) - output_limit, center(k) + output_limit)

``center`` is 0 unless the caller gives one (the set-point generator gives the
target's motion: the limit then bounds the correction on top of it).

Anti-windup, per axis: (1) conditional integration: when the output of an axis
saturates and its error pushes further into the saturation (``u - center``),
``c`` of that axis is not updated this step; (2) the integral term is clamped,
``|ki * c| <= integral_limit``. The integral starts at zero.

The step ``h(k)`` is ``dt_s`` unless the caller passes the time that really
elapsed since the previous step (``elapsed_s``, e.g. measured from the update
times of a loop that overran): then ``h(k) = clip(elapsed_s, 0, MAX_STEP_FACTOR
* dt_s)``, except that an elapsed time within :data:`STEP_TOLERANCE_S` of
``dt_s`` (floating-point noise of ``k * dt_s`` clocks) integrates exactly
``dt_s``. The bound keeps one stalled step (a loop blocked for seconds) from
dumping its whole gap into ``c``: a stall that long means the error sampled
now says little about the error during the gap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from perch.checks import is_finite_number, is_number

__all__ = ["MAX_STEP_FACTOR", "STEP_TOLERANCE_S", "DiscretePI", "PIStep"]

#: The integrated step is at most this many nominal ``dt_s`` (a longer gap since
#: the previous step integrates ``MAX_STEP_FACTOR * dt_s``).
MAX_STEP_FACTOR: float = 4.0

#: An elapsed time this close to ``dt_s`` (s) integrates exactly ``dt_s``, so a
#: loop paced at ``k * dt_s`` gives bit-identical results whatever its rounding.
STEP_TOLERANCE_S: float = 1e-9


def _vector(name: str, value: ArrayLike, n: int, minimum: float) -> NDArray[np.float64]:
    arr = np.array(np.broadcast_to(np.asarray(value, dtype=float), (n,)), dtype=float)
    if not np.all(np.isfinite(arr)) or np.any(arr < minimum):
        raise ValueError(f"{name} must be finite and >= {minimum}, got {arr.tolist()}")
    return arr


@dataclass(frozen=True)
class PIStep:
    """What one :meth:`DiscretePI.step` produced, each shape (n,).

    ``output``: the saturated command; ``p_term``, ``i_term``: the proportional
    and integral contributions (``output`` = clip(feed-forward + p + i));
    ``saturated``: which axes were clipped.
    """

    output: NDArray[np.float64]
    p_term: NDArray[np.float64]
    i_term: NDArray[np.float64]
    saturated: NDArray[np.bool_]


class DiscretePI:
    """``n`` decoupled discrete PI controllers sharing one time step ``dt_s``.

    ``kp`` (1/s), ``ki`` (1/s^2): gains, shape (n,) or scalar, >= 0;
    ``output_limit``: saturation of the output, > 0; ``integral_limit``: clamp
    of ``|ki * c|``, >= 0 (default: ``output_limit``). Units are those of the
    signals: error in m gives output in m/s.
    """

    def __init__(self, kp: ArrayLike, ki: ArrayLike, dt_s: float, output_limit: ArrayLike,
                 integral_limit: ArrayLike | None = None, n: int | None = None) -> None:
        size = n if n is not None else int(np.size(kp))
        if not (is_finite_number(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
        self._dt_s = float(dt_s)
        self._kp = _vector("kp", kp, size, 0.0)
        self._ki = _vector("ki", ki, size, 0.0)
        self._limit = _vector("output_limit", output_limit, size, 0.0)
        if np.any(self._limit <= 0):
            raise ValueError(f"output_limit must be > 0, got {self._limit.tolist()}")
        self._i_limit = _vector("integral_limit",
                                self._limit if integral_limit is None else integral_limit,
                                size, 0.0)
        self._c = np.zeros(size)

    @property
    def dt_s(self) -> float:
        """Time step, s."""
        return self._dt_s

    @property
    def size(self) -> int:
        """Number of axes ``n``."""
        return len(self._c)

    @property
    def integral(self) -> NDArray[np.float64]:
        """The accumulated error ``c`` (sum of ``e dt``), shape (n,); a copy."""
        return self._c.copy()

    @integral.setter
    def integral(self, value: ArrayLike) -> None:
        c = np.asarray(value, dtype=float).reshape(self.size)
        if not np.all(np.isfinite(c)):
            raise ValueError(f"integral must be finite, got {c.tolist()}")
        self._c = self._clamp(c)

    @property
    def kp(self) -> NDArray[np.float64]:
        """Proportional gains, shape (n,), 1/s; a copy."""
        return self._kp.copy()

    @property
    def ki(self) -> NDArray[np.float64]:
        """Integral gains, shape (n,), 1/s^2; a copy."""
        return self._ki.copy()

    def set_gains(self, kp: ArrayLike, ki: ArrayLike) -> None:
        """Change the gains (shape (n,) or scalar, >= 0) keeping the integral *term*.

        Per axis with both the old and the new ``ki`` > 0, ``c`` is rescaled so
        that ``ki * c`` is unchanged: the output does not jump by what the
        integral learned (it still jumps by the change of ``kp`` times the error).
        An axis whose new ``ki`` is 0 keeps ``c`` (unused until ``ki`` returns).
        """
        kp_new = _vector("kp", kp, self.size, 0.0)
        ki_new = _vector("ki", ki, self.size, 0.0)
        term = self._ki * self._c
        scale_ok = (self._ki > 0) & (ki_new > 0)
        c = np.where(scale_ok, term / np.where(scale_ok, ki_new, 1.0), self._c)
        self._kp, self._ki = kp_new, ki_new
        self._c = self._clamp(c)

    @property
    def i_term(self) -> NDArray[np.float64]:
        """The present integral contribution ``ki * c``, shape (n,)."""
        return self._ki * self._c

    def reset(self) -> None:
        """Zero the integral."""
        self._c = np.zeros(self.size)

    def _clamp(self, c: NDArray[np.float64]) -> NDArray[np.float64]:
        with np.errstate(divide="ignore", invalid="ignore"):
            c_max = np.where(self._ki > 0, self._i_limit / self._ki, np.inf)
        return np.clip(c, -c_max, c_max)

    def integration_step_s(self, elapsed_s: float | None) -> float:
        """The step ``h`` (s) integrated for ``elapsed_s`` since the previous step.

        None or within :data:`STEP_TOLERANCE_S` of ``dt_s``: ``dt_s`` exactly;
        otherwise ``elapsed_s`` clipped to ``[0, MAX_STEP_FACTOR * dt_s]``.
        Raises ``ValueError`` on a NaN or negative ``elapsed_s``.
        """
        if elapsed_s is None:
            return self._dt_s
        if not (is_number(elapsed_s) and not math.isnan(elapsed_s)
                and elapsed_s >= 0.0):
            raise ValueError(f"elapsed_s must be a number >= 0, got {elapsed_s!r}")
        if abs(elapsed_s - self._dt_s) < STEP_TOLERANCE_S:
            return self._dt_s
        return min(float(elapsed_s), MAX_STEP_FACTOR * self._dt_s)

    def step(self, error: ArrayLike, feedforward: ArrayLike = 0.0,
             integrand: ArrayLike | None = None, elapsed_s: float | None = None,
             center: ArrayLike = 0.0) -> PIStep:
        """Advance one step: ``error`` (desired - measured), ``feedforward``, shape (n,).

        ``integrand``: what ``c`` accumulates instead of ``error`` (shape (n,),
        e.g. the error clipped to a band so a large transient cannot wind it up);
        default ``error``. ``elapsed_s``: the time since the previous step (s);
        None: ``dt_s``. What is integrated is :meth:`integration_step_s`.
        ``center``: shape (n,), the output is limited to ``center +- output_limit``
        (and the anti-windup judges ``u - center``); default 0: ``+-output_limit``.
        The set-point generator centres it on the target's motion, so the limit
        bounds the correction on top of the robot's velocity, not the total.
        """
        h = self.integration_step_s(elapsed_s)
        e = np.asarray(error, dtype=float).reshape(self.size)
        ff = np.broadcast_to(np.asarray(feedforward, dtype=float), (self.size,))
        c0 = np.broadcast_to(np.asarray(center, dtype=float), (self.size,))
        g = e if integrand is None else np.asarray(integrand, dtype=float).reshape(self.size)
        if not (np.all(np.isfinite(e)) and np.all(np.isfinite(ff)) and np.all(np.isfinite(g))
                and np.all(np.isfinite(c0))):
            raise ValueError(f"error, feedforward, integrand and center must be finite, got "
                             f"{e.tolist()}, {ff.tolist()}, {g.tolist()}, {c0.tolist()}")
        p_term = self._kp * e
        c_new = self._clamp(self._c + g * h)
        u = ff + p_term + self._ki * c_new
        winding = (np.abs(u - c0) > self._limit) & (np.sign(e) == np.sign(u - c0))
        self._c = np.where(winding, self._c, c_new)
        i_term = self._ki * self._c
        u = ff + p_term + i_term
        out = np.clip(u, c0 - self._limit, c0 + self._limit)
        return PIStep(output=out, p_term=p_term, i_term=i_term,
                      saturated=np.abs(u - c0) > self._limit)
