"""Refinements of the resolved contact scheme on a scalar model: where the error of a damped
impact at the default step comes from, and what an exact treatment of the linear law would give.

The model is the normal part of ``wdem.interactions.mechanics.normal_resolved`` for the linear
law, one isolated contact (no other forces, so ``beta = 0``), in float64: the overlap ``d`` at the
steps, the approach rate ``u`` at the half steps, the rate memory ``wn``, with
``m d'' = -(k d + c d')`` while in contact (``k = m = 1``, ``c = 2 NDAMP``) and the default step,
``pi / 15.7`` (about 16 steps per contact). The first touch is placed at ``PHASES`` phases within a
step; the reference is the closed-form restitution (``wdem.ContactModel.restitution``, exact for
the clamped and the plain law). At 8 phases the model gives the scheme's figures of
``tests/test_onset.py`` (the unclamped law at NDAMP 0.9: -11.77% mean against the kernel's
-11.79%).

Variants:

- ``resolved``: the scheme as shipped;
- ``exact interior``: the steps in touch over their whole interval take the exact discretisation
  of the linear spring-dashpot instead of the midpoint rate: with ``a = exp(-z w h) cos(w_d h)``
  and ``b = exp(-2 z w h)`` the samples of the exact motion obey ``d+ = 2 a d - b d-``, which the
  leapfrog reproduces with ``F = K' d + C' u``, ``K' = m (1 + b - 2 a) / h^2``,
  ``C' = m (1 - b) / h``. Written as ``F = k d + C' (u + (K''/k) beta/2 - (h/2) K'' d / m)`` with
  ``K'' = 2 (k - K') / (1 - b)`` it keeps the resting contact's force ``k d`` exactly (statics
  unchanged) and is the exact force in an isolated impact;
- ``exact interior and release`` (plain law only; what the kernels do for that law since it was
  measured here): the step before the overlap closes also follows the exact motion through the
  last two samples, the contact's end ``t_r`` and the rate there ``u_r`` in closed form
  (``d(t) = exp(-z w t)(P cos w_d t + Q sin w_d t)``), and one kick brings the leapfrog rate to
  ``u_r``; the rate memory then marks the contact as ended (``RELEASED``), so that it feels
  nothing while the bodies part, whatever the overlap of the positions (they are O(h^2) off
  the true ones after the kick).

    python benchmarks/onset_refinements.py [--phases 16]

Result (``benchmarks/RESULTS.md``, "The resolved scheme on a scalar model"): the exact interior
alone takes the plain law at NDAMP 0.9 from -11.8% to +0.4% on average (2.6% in the worst phase);
with the exact release, +0.2% and 1.3%. Every other case stays within 0.6% on average and 1.7% in
the worst phase in every variant.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

import wdem

RELEASED = 1e15  # the rate memory of a contact the exact release ended (wdem.interactions.mechanics.RELEASED)
H = math.pi / 15.7  # the default step for k = m = 1 (tests/test_onset.py: 15 to 16.5 steps per contact)


def exact_coefficients(k: float, c: float, m: float, h: float):
    """(C', K'') of the exact interior (module notes), underdamped."""
    w = math.sqrt(k / m)
    z = c / (2.0 * math.sqrt(k * m))
    x = w * h
    b = math.exp(-2.0 * z * x)
    a = math.exp(-z * x) * math.cos(x * math.sqrt(1.0 - z * z))
    k1 = m * (1.0 + b - 2.0 * a) / h**2
    c1 = m * (1.0 - b) / h
    return c1, 2.0 * (k - k1) / (1.0 - b)


def resolved_force(d, un, wn, h, m, k, c, clamp, interior):
    """The resolved scheme's normal force (linear law) and new rate memory; ``interior``: the
    exact-interior variant. Mirrors ``normal_resolved`` (branch for branch, the common case
    included: it is the midpoint branch below)."""
    im, hh, au = 1.0 / m, 0.5 * h, abs(un)
    if d + au * hh <= 0.0:
        return 0.0, 0.0
    beta = un - wn if wn != 0.0 else 0.0
    dp = max(d, 0.0)
    spring = k * dp
    phi = min(max(0.5 + d / (au * h), 0.0), 1.0) if d < au * hh else 1.0
    ue = (un + 0.5 * beta - hh * im * spring) / (1.0 + hh * im * c * phi)
    if un > 0.0 and d <= un * hh:  # onset inside the interval
        el = hh + d / un
        damp = c * max(ue, 0.0) * el / h
    elif d - abs(ue) * hh >= 0.0:  # in touch over the whole interval
        if interior and c > 0.0:
            c1, k2 = exact_coefficients(k, c, m, h)
            damp = c1 * (un + (k2 / k) * 0.5 * beta - hh * im * k2 * dp)
        else:
            damp = c * ue
    else:  # release inside the interval
        x_max = d + abs(ue) * hh
        damp = c * ue * x_max / (abs(ue) * h) if x_max > 0.0 else 0.0
    fn = spring + damp
    if clamp:
        fn = max(fn, 0.0)
    return fn, un - h * fn * im


def exact_release_force(d, un, wn, h, m, k, c):
    """The exact interior and release (plain law, isolated contact; module notes), as
    ``exact_linear`` in ``wdem.interactions.mechanics``."""
    if wn == RELEASED:  # ended by the release: nothing while parting, a new contact if approaching
        if un <= 0.0:
            return 0.0, RELEASED
        wn = 0.0
    if wn == 0.0 or (d <= 0.0 and un >= 0.0):  # onset: as the resolved scheme
        return resolved_force(d, un, wn, h, m, k, c, False, True)
    w = math.sqrt(k / m)
    z = c / (2.0 * math.sqrt(k * m))
    s, wd = z * w, w * math.sqrt(1.0 - z * z)
    p = d  # d(t) = exp(-s t) (p cos wd t + q sin wd t), t from this step, through the last sample
    q = (p * math.cos(wd * h) - (d - h * un) * math.exp(-s * h)) / math.sin(wd * h)
    d_next = math.exp(-s * h) * (p * math.cos(wd * h) + q * math.sin(wd * h))
    if d > 0.0 and d_next > 0.0:
        u_next = (d_next - d) / h
        return m * (un - u_next) / h, u_next
    th = math.atan2(p, -q)  # the contact's end: the root nearest this step
    t_r = th / wd
    u_r = math.exp(-s * t_r) * ((-s * p + wd * q) * math.cos(th) + (-s * q - wd * p) * math.sin(th))
    return m * (un - u_r) / h, RELEASED  # one kick to the rate at the end of contact


def restitution(ndamp: float, clamp: bool, phase: float, variant: str) -> float:
    m, k, c = 1.0, 1.0, 2.0 * ndamp
    d, u, wn = -(2.0 + phase) * H, 1.0, 0.0  # closing at unit speed, first touch `phase` into a step
    for _ in range(400):
        if variant == "exact interior and release":
            f, wn = exact_release_force(d, u, wn, H, m, k, c)
        else:
            f, wn = resolved_force(d, u, wn, H, m, k, c, clamp, variant == "exact interior")
        u -= H * f / m
        d += H * u
        if d < -5.0 * H:
            break
    return -u


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--phases", type=int, default=16)
    args = ap.parse_args(argv)
    print("| NDAMP | law | variant | e | mean error | worst phase |")
    print("|---|---|---|---|---|---|")
    for ndamp in (0.1, 0.3, 0.5, 0.7, 0.9):
        for clamp in (True, False):
            e_ref = wdem.ContactModel.restitution(ndamp, clamp)
            variants = ["resolved", "exact interior"] + ([] if clamp else ["exact interior and release"])
            for variant in variants:
                err = np.array([restitution(ndamp, clamp, i / args.phases, variant) / e_ref - 1.0
                                for i in range(args.phases)])
                print(f"| {ndamp} | {'clamped' if clamp else 'plain'} | {variant} | {e_ref:.5f} | "
                      f"{100 * err.mean():+.2f}% | {100 * np.abs(err).max():.2f}% |")


if __name__ == "__main__":
    main()
