"""Reference solutions shared by the verification tests."""

from __future__ import annotations

import math

import numpy as np


def solve_ivp(*args, **kwargs):
    """scipy's ``solve_ivp``, imported when first needed (CUDA hosts without scipy run the rest)."""
    from scipy.integrate import solve_ivp as _solve_ivp

    return _solve_ivp(*args, **kwargs)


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
    """Liquid-bridge force [N] at surface gap ``s`` (paper eqs. 7-9, Karajan et al., as read with
    Rabinovich et al. 2005), ``r2=None`` for a wall (r_bar = 2 r1, the sphere's own bridge
    volume); returns (F, s_crit)."""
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


def hertz_beta(restitution: float) -> float:
    """``beta = ln e / sqrt(ln^2 e + pi^2)`` (<= 0; 0 for e = 1), the damping parameter of the
    Hertz-Mindlin law (Tsuji et al. 1992, as LIGGGHTS ``model hertz``)."""
    if restitution >= 1.0:
        return 0.0
    le = math.log(restitution)
    return le / math.sqrt(le * le + math.pi**2)


def hertz_elastic_impact(e_star: float, r_star: float, m_star: float, v: float) -> tuple[float, float]:
    """Analytic elastic Hertz impact (Johnson 1985, ch. 11) at approach speed ``v``:
    ``F = 4/3 E* sqrt(R*) d^(3/2)``; returns (duration, maximum overlap):
    ``d_max = (15 m* v^2 / (16 E* sqrt(R*)))^(2/5)``,
    ``t_c = 2 (d_max / v) int_0^1 (1 - x^(5/2))^(-1/2) dx = (4/5) B(2/5, 1/2) d_max / v``
    (= 2.9432 d_max / v = 2.8682 (m*^2 / (R* E*^2 v))^(1/5))."""
    from scipy.special import beta

    d_max = (15.0 * m_star * v * v / (16.0 * e_star * math.sqrt(r_star))) ** 0.4
    return 0.8 * beta(0.4, 0.5) * d_max / v, d_max


def hertz_damped_impact(e_star: float, r_star: float, m_star: float, v: float, restitution: float,
                        clamp: bool = False) -> tuple[float, float, float]:
    """ODE solution (scipy DOP853, rtol 1e-11) of a normal impact under the damped Hertz law
    ``m* d'' = -F``, ``F = 4/3 E* sqrt(R*) d^(3/2) + D_n d'`` (``d'`` the approach rate),
    ``D_n = 2 zeta sqrt(m* S_n)``, ``S_n = 2 E* sqrt(R* d)``, ``zeta = -sqrt(5/6) beta``
    (:func:`hertz_beta`), clamped at ``F >= 0`` or not. The contact ends when the overlap
    (unclamped) or the force (clamped) returns to zero. Returns (restitution, duration,
    maximum overlap)."""
    kh = 4.0 / 3.0 * e_star * math.sqrt(r_star)
    zeta = -math.sqrt(5.0 / 6.0) * hertz_beta(restitution)

    def force(d, dd):
        d = max(d, 0.0)
        f = kh * d**1.5 + 2.0 * zeta * math.sqrt(m_star * 2.0 * e_star * math.sqrt(r_star * d)) * dd
        return max(f, 0.0) if clamp else f

    def rhs(t, y):
        return [y[1], -force(y[0], y[1]) / m_star]

    def end(t, y):
        if t <= 0.0:
            return 1.0
        return force(y[0], y[1]) if clamp else y[0]

    end.terminal = True
    end.direction = -1

    def peak(t, y):
        return y[1]

    peak.direction = -1
    t_c, d_max = hertz_elastic_impact(e_star, r_star, m_star, v)
    sol = solve_ivp(rhs, (0.0, 20.0 * t_c), [0.0, v], method="DOP853", events=[end, peak], rtol=1e-11,
                    atol=[1e-14 * d_max, 1e-14 * v], max_step=t_c / 1000, first_step=1e-9 * t_c)
    return -float(sol.y_events[0][0][1]) / v, float(sol.t_events[0][0]), float(sol.y_events[1][0][0])


def hertz_mindlin_oblique_impact(e_star: float, g_star: float, r: float, m: float, vn: float, vt: float,
                                 fric: float, inertia: float | None = None) -> tuple[float, float]:
    """ODE solution (scipy DOP853, rtol 1e-11, phases joined at events) of an undamped oblique
    impact of a sphere (radius ``r``, mass ``m``, no initial spin) on a rigid plane under
    Hertz-Mindlin: normal ``F_n = 4/3 E* sqrt(r) d^(3/2)``; tangential Cundall-Strack spring
    ``F_t = -K_t xi``, ``K_t = 8 G* sqrt(r d)``, ``xi' = v_c`` (the contact point's tangential
    velocity ``v_c = v_t - r w``) while ``|K_t xi| < FRIC F_n``; at the cap ``F_t = -FRIC F_n
    sign(xi)`` and ``xi = sign(xi) FRIC E* d / (6 G*)`` (the spring the cap allows), which
    holds while ``sign(xi) v_c >= d/dt`` of it, then sticks again. Friction torque
    ``-r F_t`` about the axis that spins the sphere towards rolling; lever arm ``r``.
    Normal speed ``vn`` towards the plane, tangential ``vt``; returns (vt', w') after the
    contact (``w'`` > 0 in the rolling sense of ``vt`` > 0)."""
    inertia = 0.4 * m * r * r if inertia is None else inertia
    kh = 4.0 / 3.0 * e_star * math.sqrt(r)
    kxi = fric * e_star / (6.0 * g_star)
    t_c, d_max = hertz_elastic_impact(e_star, r, m, vn)
    scale = max(vn, abs(vt))

    def rhs_for(mode):  # mode 0: stick; +-1: sliding with sign(xi) = mode
        def rhs(t, y):
            d, dd, v, w, xi = y
            d = max(d, 0.0)
            fn = kh * d**1.5
            ft = -8.0 * g_star * math.sqrt(r * d) * xi if mode == 0 else -mode * fric * fn
            return [dd, -fn / m, ft / m, -r * ft / inertia, (v - r * w) if mode == 0 else mode * kxi * dd]

        return rhs

    def end(t, y):
        return y[0] if t > 0.0 else 1.0

    end.terminal = True
    end.direction = -1

    def to_slip(t, y):
        return abs(y[4]) - kxi * y[0]

    to_slip.terminal = True
    to_slip.direction = 1

    def to_stick_for(s):
        def to_stick(t, y):
            return s * (y[2] - r * y[3]) - kxi * y[1]

        to_stick.terminal = True
        to_stick.direction = -1
        return to_stick

    y = np.array([0.0, vn, vt, 0.0, 0.0])
    t = 0.0
    mode = 0 if abs(vt) <= kxi * vn else (1 if vt > 0 else -1)
    atol = [1e-14 * d_max, 1e-14 * scale, 1e-14 * scale, 1e-14 * scale / r, 1e-14 * d_max]
    for _ in range(100):
        events = [end, to_slip if mode == 0 else to_stick_for(mode)]
        sol = solve_ivp(rhs_for(mode), (t, t + 4.0 * t_c), y, method="DOP853", events=events, rtol=1e-11,
                        atol=atol, max_step=t_c / 200)
        if sol.status != 1:
            raise RuntimeError("oblique impact ODE: no contact end found")
        if len(sol.t_events[0]):
            y_end = sol.y_events[0][0]
            return float(y_end[2]), float(y_end[3])
        t = float(sol.t_events[1][0])
        y = sol.y_events[1][0].copy()
        if mode == 0:
            mode = 1 if y[4] > 0.0 else -1
            y[4] = mode * kxi * y[0]
        else:
            mode = 0
    raise RuntimeError("oblique impact ODE: too many stick-slip phases")
