"""Time curves: the analogue of LS-DYNA's ``*DEFINE_CURVE`` (load curves).

A :class:`Curve` is piecewise linear between its points and constant beyond the first and
last ones. Values are scalars or 3-vectors. Curves are evaluated on the device by the
kernels that use them (wall motion, belt velocity), including their exact time integral
(positions from velocity curves), so a captured CUDA graph needs no host help.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Curve"]


class Curve:
    """A piecewise-linear function of time.

    Args:
        times: strictly increasing abscissae [time], at least one.
        values: ordinates, one per time: scalars (shape (m,)) or 3-vectors (shape (m, 3)),
            in the unit of what the curve drives (e.g. [length/time] for a velocity).

    Beyond the first and last time the curve keeps its end values.
    """

    def __init__(self, times, values) -> None:
        try:
            t = np.asarray(times, dtype=np.float64).reshape(-1)
            v = np.asarray(values, dtype=np.float64)
        except (TypeError, ValueError):
            raise TypeError(f"Curve: times and values must be numbers (times (m,), values (m,) or (m, 3)), got "
                            f"{times!r}, {values!r}") from None
        if t.size == 0:
            raise ValueError("Curve: needs at least one point")
        if v.ndim == 1:
            v = v.reshape(-1, 1)
        if v.ndim != 2 or v.shape[0] != t.size or v.shape[1] not in (1, 3):
            raise ValueError(
                f"Curve: values must have shape ({t.size},) or ({t.size}, 3) to match {t.size} times, got {np.shape(values)}"
            )
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
            raise ValueError("Curve: times and values must be finite")
        if t.size > 1 and np.any(np.diff(t) <= 0.0):
            raise ValueError("Curve: times must be strictly increasing")
        self.times = t
        self.values = v
        self.dim = v.shape[1]

    def __call__(self, t: float) -> np.ndarray | float:
        """Value at time ``t`` (scalar curves give a float)."""
        out = np.array([np.interp(t, self.times, self.values[:, k]) for k in range(self.dim)])
        return float(out[0]) if self.dim == 1 else out

    def integral(self, t: float) -> np.ndarray | float:
        """``int_0^t curve(s) ds`` (exact for the piecewise-linear curve)."""
        out = np.array([_integral(self.times, self.values[:, k], t) - _integral(self.times, self.values[:, k], 0.0)
                        for k in range(self.dim)])
        return float(out[0]) if self.dim == 1 else out

    def cumulative(self) -> np.ndarray:
        """``int_{t_0}^{t_k} curve`` at every point, shape (m, dim)."""
        dt = np.diff(self.times)[:, None]
        seg = 0.5 * (self.values[1:] + self.values[:-1]) * dt
        return np.vstack([np.zeros((1, self.dim)), np.cumsum(seg, axis=0)])

    def __repr__(self) -> str:
        return f"Curve({self.times.size} points, dim={self.dim})"


def _integral(times: np.ndarray, values: np.ndarray, t: float) -> float:
    """``int_{t_0}^t`` of a piecewise-linear, end-constant curve (negative for t < t_0)."""
    if t <= times[0] or times.size == 1:
        return float(values[0] * (t - times[0])) if times.size == 1 or t <= times[0] else 0.0
    total = 0.0
    for k in range(times.size - 1):
        a, b = times[k], times[k + 1]
        if t <= a:
            break
        hi = min(t, b)
        va = values[k]
        vh = va + (values[k + 1] - va) * (hi - a) / (b - a)
        total += 0.5 * (va + vh) * (hi - a)
    if t > times[-1]:
        total += values[-1] * (t - times[-1])
    return float(total)
