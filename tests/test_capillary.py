"""Capillary bridges, CAP = 1.

Reference: our reading of the paper's eqs. 7-9 (Karajan et al.; Rabinovich et al. 2005), written
out independently below in float64:
V = 4/3 pi (r1^3 + r2^3) CAPVOL / 10, s_crit = (1 + CAPANG/2) V^(1/3),
r_bar = 2 r1 r2 / (r1 + r2), F = 2 pi GAMMA r_bar cos(CAPANG) / (1 + s / (2 d_sp)),
2 d_sp = -s + sqrt(s^2 + 2 V / (pi r_bar)); walls: r_bar = 2 r, V of the sphere alone.

The force is measured kinematically: one sphere fixed, the other at rest at the prescribed
gap; after one step of dt its velocity is dt F / m (no gravity, no contact). In float32
the kernel's arithmetic and the velocity read-back are good to ~1e-6 relative, so the
project's tolerance of 1e-4 is a real check of the formula.
"""

import math

import numpy as np
import pytest

import wdem
from helpers import capillary_force

GAMMA = 0.072  # water [N/m]
CAPVOL = 0.05
CAPANG = 0.2  # [rad]
MAT = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)


def wet(**kw):
    return wdem.ContactModel(ndamp=0.0, fric=0.0, cap=1, gamma=GAMMA, capvol=CAPVOL, capang=CAPANG, **kw)


def ref_force(r1, r2, s, wall=False):
    return capillary_force(GAMMA, CAPVOL, CAPANG, r1, None if wall else r2, s)


class Pair:
    """Sphere 0 fixed at the origin, sphere 1 free on the +x axis; ``force(gap)`` places sphere 1
    at rest at that gap and returns the x force on it after one step (negative: attraction)."""

    def __init__(self, r1, r2, start_gap, contact=None):
        self.r1, self.r2 = r1, r2
        scene = wdem.Scene(gravity=(0, 0, 0), contact=contact or wet())
        scene.add_spheres([[0, 0, 0], [r1 + r2 + start_gap, 0, 0]], [r1, r2], material=MAT,
                          fixed=np.array([True, False]))
        self.sim = scene.build(device="cpu", dt=1e-6)
        self.m = self.sim.masses()[1]

    def force(self, gap):
        st = self.sim.state.numpy()
        st["x"][1] = (self.r1 + self.r2 + gap, 0.0, 0.0)
        st["v"][1] = 0.0
        self.sim.state.assign(st)
        self.sim.step(1)
        return float(self.sim.velocities()[1, 0]) * self.m / self.sim.dt


@pytest.mark.parametrize("ratio", [1.0, 3.0])
def test_bridge_force_vs_gap(ratio):
    r2 = 1e-3
    r1 = ratio * r2
    pair = Pair(r1, r2, start_gap=-1e-9)  # touching: the bridge forms
    pair.force(-1e-9)
    _, s_crit = ref_force(r1, r2, 0.0)
    for frac in (1e-6, 0.05, 0.2, 0.5, 0.9, 0.999):
        s = frac * s_crit
        f_ref, _ = ref_force(r1, r2, s)
        f = -pair.force(s)
        assert abs(f / f_ref - 1.0) < 1e-4, f"gap {frac} s_crit: F = {f:.7g}, formula {f_ref:.7g}"
    # continuous at gap 0: the value just outside contact is the contact value 2 pi GAMMA r_bar cos
    f0 = 2.0 * math.pi * GAMMA * (2 * r1 * r2 / (r1 + r2)) * math.cos(CAPANG)
    assert abs(-pair.force(1e-9 * s_crit) / f0 - 1.0) < 1e-4
    # zero beyond the rupture gap
    assert pair.force(1.001 * s_crit) == 0.0


def test_bridge_hysteresis():
    r = 1e-3
    _, s_crit = ref_force(r, r, 0.0)
    pair = Pair(r, r, start_gap=0.5 * s_crit)
    # approach without touching: no bridge, no force
    for frac in (0.5, 0.3, 0.1, 0.01):
        assert pair.force(frac * s_crit) == 0.0
    # touch, then separate: force until s_crit, then none
    pair.force(-1e-9)
    for frac in (0.1, 0.5, 0.99):
        assert pair.force(frac * s_crit) < 0.0
    assert pair.force(1.01 * s_crit) == 0.0
    # re-approach without touching: still none
    for frac in (0.9, 0.5, 0.1):
        assert pair.force(frac * s_crit) == 0.0


@pytest.mark.parametrize("wall", ["plane", pytest.param("mesh", marks=pytest.mark.slow)])  # the mesh case is heavy
# (about 15 s on 2 cores): CI runs the plane's pull-off
def test_wall_bridge_pull_off(wall):
    # a sphere touching a wet wall: pull-off force 4 pi GAMMA r cos(CAPANG) (r_bar = 2 r), 1e-4;
    # and the wall law of the gap with the sphere's own bridge volume
    r = 1e-3
    scene = wdem.Scene(gravity=(0, 0, 0), contact=wet())
    scene.add_spheres([[0.0, 0.0, r - 1e-9]], r, material=MAT)
    if wall == "plane":
        scene.add_plane((0, 0, 0), (0, 0, 1))
    else:
        v = np.array([[-0.01, -0.01, 0], [0.01, -0.01, 0], [0.01, 0.01, 0], [-0.01, 0.01, 0]])
        scene.add_mesh((v, np.array([[0, 1, 2], [0, 2, 3]])))
    sim = scene.build(device="cpu", dt=1e-6)
    m = sim.masses()[0]
    sim.step(1)  # touching: the bridge forms

    def force(gap):
        st = sim.state.numpy()
        st["x"][0] = (0.0, 0.0, r + gap)
        st["v"][0] = 0.0
        sim.state.assign(st)
        sim.step(1)
        return float(sim.velocities()[0, 2]) * m / sim.dt

    pull_off = 4.0 * math.pi * GAMMA * r * math.cos(CAPANG)
    assert abs(-force(0.0) / pull_off - 1.0) < 1e-4
    _, s_crit = ref_force(r, None, 0.0, wall=True)
    for frac in (0.1, 0.6):
        f_ref, _ = ref_force(r, None, frac * s_crit, wall=True)
        assert abs(-force(frac * s_crit) / f_ref - 1.0) < 1e-4
    assert force(1.01 * s_crit) == 0.0
    assert force(0.5 * s_crit) == 0.0  # broken: does not re-form without touching


@pytest.mark.parametrize("weight_ratio,stays", [(0.5, True), (2.0, False)])
def test_hanging_sphere(weight_ratio, stays):
    # a sphere hanging below a fixed one by a bridge: it stays when m g is below the largest
    # capillary force 2 pi GAMMA r_bar cos(CAPANG) (in contact), and falls when above
    r = 1e-3
    f0 = 2.0 * math.pi * GAMMA * r * math.cos(CAPANG)
    vol = 4.0 / 3.0 * math.pi * r**3
    rho = weight_ratio * f0 / (9.81 * vol)
    mat = wdem.Material(density=rho, youngs_modulus=5e6, poisson_ratio=0.3)
    contact = wdem.ContactModel(ndamp=0.5, fric=0.0, cap=1, gamma=GAMMA, capvol=CAPVOL, capang=CAPANG)
    scene = wdem.Scene(gravity=(0, 0, -9.81), contact=contact)
    scene.add_spheres([[0, 0, 0], [0, 0, -2 * r + 1e-7]], r, material=mat, fixed=np.array([True, False]))
    sim = scene.build(device="cpu")
    sim.run(0.05)
    z = sim.positions()[1, 2]
    _, s_crit = ref_force(r, r, 0.0)
    if stays:
        # held in contact, at the overlap where the spring balances bridge minus weight
        kn = contact.normk * mat.bulk_modulus * r / 2.0
        z_eq = -2 * r + (f0 - weight_ratio * f0) / kn
        assert abs(z - z_eq) < 1e-3 * r, f"z = {z:.7g}, equilibrium {z_eq:.7g}"
    else:
        assert z < -2 * r - 2 * s_crit


def test_capillary_validation():
    with pytest.raises(ValueError, match="gamma"):
        wdem.ContactModel(cap=1, gamma=-1.0, capvol=0.1)
    with pytest.raises(ValueError, match="capvol"):
        wdem.ContactModel(cap=1, gamma=0.07, capvol=0.0)
    with pytest.warns(UserWarning, match="degrees"):
        wdem.ContactModel(cap=1, gamma=0.07, capvol=0.1, capang=10.0)


def pile_angle(name: str, nx: int = 10, nz: int = 6, duration: float = 300.0) -> float:
    """Angle of repose [deg] of a square column of the preset's spheres (r = 1 mm, kg-mm-ms units)
    collapsed onto a plane: the slope of the heap's outer envelope between 25% and 75% of its
    height."""
    from wdem import presets

    p = presets.preset(name)
    rng = np.random.default_rng(0)
    a = 2.05
    g = (np.arange(nx) - (nx - 1) / 2) * a
    pos = np.array([[x, y, 1.0 + a * k] for k in range(nz) for x in g for y in g])
    pos += rng.uniform(-0.05, 0.05, pos.shape)
    rad = rng.uniform(0.9, 1.0, len(pos))
    scene = wdem.Scene(gravity=presets.GRAVITY, contact=p.contact)
    scene.add_spheres(pos, rad, material=p.material)
    scene.add_plane((0, 0, 0), (0, 0, 1))
    sim = scene.build(device="cpu")
    sim.run(duration)
    x = sim.positions()
    rho = np.hypot(x[:, 0] - x[:, 0].mean(), x[:, 1] - x[:, 1].mean())
    order = np.argsort(-rho)
    envelope = np.maximum.accumulate((x[:, 2] + rad)[order])
    h = envelope.max()
    sel = (envelope > 0.25 * h) & (envelope < 0.75 * h)
    slope = np.polyfit(rho[order][sel], envelope[sel], 1)[0]
    return math.degrees(math.atan(-slope))


@pytest.mark.slow  # heavy (a minute or more on 2 cores); wet cohesion runs in CI in the hanging-sphere and pull-off tests
def test_wet_sand_pile_stands_steeper_than_dry():
    # the paper's presets (section 4.1): the same column of wet sand (liquid bridges, GAMMA =
    # 7.2e-8 kN/mm, about 4 times a grain's weight) and of dry sand collapses into a heap; the
    # bridges hold the wet heap at a larger angle of repose
    dry = pile_angle("dry_sand")
    wet = pile_angle("wet_sand")
    print(f"angle of repose: dry sand {dry:.1f} deg, wet sand {wet:.1f} deg")
    assert wet > dry + 10.0


@pytest.mark.slow  # heavy (a minute or more on 2 cores); the presets' bridges run in CI in the hanging-sphere and pull-off tests
def test_funnel_example_runs(tmp_path):
    # the funnel example runs at a tiny size and writes its plot and numbers
    import json
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "examples" / "funnel_study.py"
    subprocess.run([sys.executable, str(script), "--device", "cpu", "--out", str(tmp_path), "--duration", "60",
                    "--layers", "3"], check=True, capture_output=True)
    assert (tmp_path / "funnel_study.png").stat().st_size > 10_000
    res = json.loads((tmp_path / "funnel_study.json").read_text())
    assert [r["name"] for r in res] == ["foamed_clay", "dry_sand", "wet_sand", "fresh_concrete", "water"]
    for r in res:
        frac = np.asarray(r["discharged_kg"]) / r["total_kg"]
        assert np.all(np.isfinite(frac)) and np.all(np.diff(frac) >= 0) and 0.0 <= frac[-1] <= 1.0
