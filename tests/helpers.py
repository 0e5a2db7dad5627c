"""Reference solutions shared by the verification tests."""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp


def linear_restitution(z: float) -> float:
    """Restitution of the unclamped linear spring-dashpot: e = exp(-pi z / sqrt(1 - z^2))."""
    return math.exp(-math.pi * z / math.sqrt(1.0 - z * z))


def spring_dashpot_impact(k: float, m_eff: float, z: float, v0: float, clamp: bool) -> tuple[float, float]:
    """ODE solution of a normal impact: m x'' = -F, F = k x + c x' (x the overlap, c = 2 z sqrt(m k)),
    clamped at F >= 0 or not. Returns (restitution, duration of nonzero force)."""
    c = 2.0 * z * math.sqrt(m_eff * k)

    def force(x, xd):
        f = k * x + c * xd
        return max(f, 0.0) if clamp else f

    def rhs(t, y):
        return [y[1], -force(y[0], y[1]) / m_eff]

    def end(t, y):
        if clamp:
            return (k * y[0] + c * y[1]) if t > 0 else 1.0
        return y[0] if t > 0 else 1.0

    end.terminal = True
    end.direction = -1
    t_max = 10.0 * math.pi / math.sqrt(k / m_eff)
    sol = solve_ivp(rhs, (0.0, t_max), [0.0, v0], events=end, rtol=1e-11, atol=1e-14, max_step=t_max / 2000)
    t_end = float(sol.t_events[0][0])
    v_end = float(sol.y_events[0][0][1])
    return -v_end / v0, t_end


def drop_apexes(k: float, m: float, z: float, gap0: float, g: float, n: int, clamp: bool = True) -> list[float]:
    """Successive apex heights (gap above touching) of a sphere dropped from rest at gap ``gap0``
    onto a fixed sphere. Flight is ballistic (exact); each contact is the ODE
    m gap'' = -m g + F(-gap, -gap'), F = k d + c d' (clamped at F >= 0 or not), solved from
    touch-down to lift-off (gap = 0 again); the next apex is v^2 / (2 g)."""
    c = 2.0 * z * math.sqrt(m * k)

    def rhs(t, y):
        gap, vel = y
        f = 0.0
        if gap < 0.0:
            f = -k * gap - c * vel
            if clamp:
                f = max(f, 0.0)
        return [vel, -g + f / m]

    def lift_off(t, y):
        return y[0] if t > 0 else -1.0

    lift_off.terminal = True
    lift_off.direction = 1
    t_c = math.pi * math.sqrt(m / k)
    out: list[float] = []
    h = gap0
    for _ in range(n):
        v = -math.sqrt(2.0 * g * h)
        sol = solve_ivp(rhs, (0.0, 50 * t_c), [0.0, v], events=lift_off, rtol=1e-11, atol=1e-15, max_step=t_c / 200)
        v_up = float(sol.y_events[0][0][1])
        h = v_up * v_up / (2.0 * g)
        out.append(h)
    return out


def capillary_force(gamma: float, capvol: float, capang: float, r1: float, r2: float | None, s: float):
    """Liquid-bridge force [N] at surface gap ``s`` (SPEC 2, paper eqs. 7-9, Rabinovich et al. 2005),
    ``r2=None`` for a wall (r_bar = 2 r1, the sphere's own bridge volume); returns (F, s_crit)."""
    if r2 is None:
        rbar, vol = 2.0 * r1, 4.0 / 3.0 * math.pi * r1**3 * capvol / 10.0
    else:
        rbar, vol = 2.0 * r1 * r2 / (r1 + r2), 4.0 / 3.0 * math.pi * (r1**3 + r2**3) * capvol / 10.0
    s_crit = (1.0 + capang / 2.0) * vol ** (1.0 / 3.0)
    f0 = 2.0 * math.pi * gamma * rbar * math.cos(capang)
    if s > s_crit:
        return 0.0, s_crit
    if s <= 0.0:
        return f0, s_crit
    two_dsp = -s + math.sqrt(s * s + 2.0 * vol / (math.pi * rbar))
    return f0 / (1.0 + s / two_dsp), s_crit


def pair_energy(x: np.ndarray, r: np.ndarray, kn_of_pair, planes=()) -> float:
    """Elastic energy 0.5 Kn d^2 stored in all sphere-sphere and sphere-plane overlaps."""
    from scipy.spatial import cKDTree

    tree = cKDTree(x)
    pairs = tree.query_pairs(2.0 * r.max(), output_type="ndarray")
    e = 0.0
    if len(pairs):
        i, j = pairs[:, 0], pairs[:, 1]
        d = r[i] + r[j] - np.linalg.norm(x[i] - x[j], axis=1)
        m = d > 0
        e += 0.5 * float(np.sum(kn_of_pair(i[m], j[m]) * d[m] ** 2))
    for p, n, kn_wall in planes:
        d = r - (x - np.asarray(p)) @ np.asarray(n)
        m = d > 0
        e += 0.5 * float(np.sum(kn_wall[m] * d[m] ** 2))
    return e


def add_closed_box(scene, side: float):
    """Six inward-facing planes bounding the cube [0, side]^3; returns their (point, normal) pairs."""
    planes = []
    for ax in range(3):
        for pt, sign in ((0.0, 1.0), (side, -1.0)):
            p = np.zeros(3)
            p[ax] = pt
            n = np.zeros(3)
            n[ax] = sign
            scene.add_plane(p, n)
            planes.append((p, n))
    return planes
