"""Discrete PI controllers with an explicit time step, anti-windup and saturation (eq. 5, 6).

One :class:`DiscretePI` runs ``n`` decoupled axes. Per step, with the error
``e(k)`` (desired minus measured, so a positive error asks for a positive
output) and a feed-forward ``ff(k)``::

    c(k)   = c(k-1) + e(k) * dt_s                    # explicit dt (eq. 6 erratum)
    u(k)   = ff(k) + kp * e(k) + ki * c(k)           # eq. 5
    out(k) = clip(u(k), -output_limit, output_limit)

Anti-windup, per axis: (1) conditional integration: when the output of an
axis saturates and its error pushes further into the saturation, ``c`` of
that axis is not updated this step; (2) the integral term is clamped,
``|ki * c| <= integral_limit``. The integral starts at zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["DiscretePI", "PIStep"]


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
        if not (isinstance(dt_s, int | float) and np.isfinite(dt_s) and dt_s > 0):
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

    def step(self, error: ArrayLike, feedforward: ArrayLike = 0.0,
             integrand: ArrayLike | None = None) -> PIStep:
        """Advance one ``dt_s``: ``error`` (desired - measured), ``feedforward``, shape (n,).

        ``integrand``: what ``c`` accumulates instead of ``error`` (shape (n,),
        e.g. the error clipped to a band so a large transient cannot wind it up);
        default ``error``.
        """
        e = np.asarray(error, dtype=float).reshape(self.size)
        ff = np.broadcast_to(np.asarray(feedforward, dtype=float), (self.size,))
        g = e if integrand is None else np.asarray(integrand, dtype=float).reshape(self.size)
        if not (np.all(np.isfinite(e)) and np.all(np.isfinite(ff)) and np.all(np.isfinite(g))):
            raise ValueError(f"error, feedforward and integrand must be finite, got "
                             f"{e.tolist()}, {ff.tolist()}, {g.tolist()}")
        p_term = self._kp * e
        c_new = self._clamp(self._c + g * self._dt_s)
        u = ff + p_term + self._ki * c_new
        winding = (np.abs(u) > self._limit) & (np.sign(e) == np.sign(u))
        self._c = np.where(winding, self._c, c_new)
        i_term = self._ki * self._c
        u = ff + p_term + i_term
        out = np.clip(u, -self._limit, self._limit)
        return PIStep(output=out, p_term=p_term, i_term=i_term, saturated=np.abs(u) > self._limit)
