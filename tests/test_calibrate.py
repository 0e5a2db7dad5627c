"""wdem.calibrate: the standard experiments and the fit of contact parameters to targets.

References, one per test: a synthetic cone of known slope for the heap-angle measurement; the
closed-form restitution of the linear spring-dashpot (``ContactModel.restitution``, Schwager &
Poeschel 2007) for the drop test; Beverloo's correlation for the silo discharge; a smooth
synthetic objective with a known minimiser for the fit machinery; the valid ranges of the law's
fields for the bounds checks.
"""

import math

import numpy as np
import pytest

import wdem
from wdem import calibrate as cal

MAT = wdem.Material(density=2500.0, youngs_modulus=4e7, poisson_ratio=0.3)


def _lattice_cone(radius: float, angle_deg: float, d: float, seed: int = 0) -> np.ndarray:
    """Centres of a cubic lattice of spheres (diameter d) filling a cone of the given slope."""
    rng = np.random.default_rng(seed)
    h = radius * math.tan(math.radians(angle_deg))
    g = np.arange(-radius, radius, d)
    pts = np.array([[x, y, z] for x in g for y in g for z in np.arange(0.5 * d, h, d)])
    rr = np.hypot(pts[:, 0], pts[:, 1])
    keep = pts[:, 2] + 0.5 * d <= h * (1.0 - rr / radius) + 1e-12
    return pts[keep] + rng.uniform(-0.05 * d, 0.05 * d, (int(keep.sum()), 3))


@pytest.mark.parametrize("angle", [25.0, 32.0, 40.0])
def test_heap_angle_of_a_lattice_cone(angle):
    # a cone 25 diameters in base radius filled with a jittered cubic lattice: the fitted surface
    # slope is its slope to 1.5 deg (the staircase of lattice layers one diameter high biases a
    # heap this size low by up to 0.7 deg: measured 31.3 deg for 32; smaller heaps more, see the
    # module notes)
    d = 4e-3
    x = _lattice_cone(25 * d, angle, d)
    assert cal.heap_angle(x, np.full(len(x), 0.5 * d)) == pytest.approx(angle, abs=1.5)


def test_heap_angle_rejects_a_flat_layer():
    g = np.arange(0.0, 0.05, 4e-3)
    x = np.array([[a, b, 2e-3] for a in g for b in g])
    with pytest.raises(ValueError, match="surface points"):
        cal.heap_angle(x, np.full(len(x), 2e-3))


def test_drop_restitution_matches_the_linear_law():
    # one sphere dropped 5 cm onto a plane: e = sqrt(h1 / h0) against the closed-form restitution
    # of the clamped linear spring-dashpot at its NDAMP. Tolerance 2%: the resolved contact
    # scheme is within 1% at the default step, and gravity acting during the contact shifts the
    # rebound by about g / (omega v) = 0.4% here (omega = sqrt(K / m) = 2.8e3 /s, v = 1 m/s);
    # measured 0.3% (NDAMP 0.2) and 1.4% (NDAMP 0.5)
    test = cal.DropTest(radius=2e-3, drop_height=0.05, bounces=2, quantity="restitution")
    z = [0.2, 0.5]
    e = test.evaluate([wdem.ContactModel(ndamp=v) for v in z], MAT, "cpu")
    for v, got in zip(z, e):
        assert got == pytest.approx(wdem.ContactModel.restitution(v), rel=0.02), (v, got)
    h = cal.bounce_heights(wdem.ContactModel(ndamp=0.2), MAT, drop_height=0.05, radius=2e-3, bounces=2)
    # successive apexes fall by e^2 each (the same restitution at each impact, to the same 2%)
    e2 = wdem.ContactModel.restitution(0.2) ** 2
    assert h[0] == pytest.approx(0.05 * e2, rel=0.04) and h[1] == pytest.approx(h[0] * e2, rel=0.04)


def test_drop_test_bad_input():
    with pytest.raises(ValueError, match="quantity"):
        cal.DropTest(quantity="height")
    with pytest.raises(ValueError, match="> 0"):
        cal.DropTest(drop_height=-1.0)


def test_repose_angle_frictionless_is_flat_and_friction_builds_a_heap():
    # a small lifted cylinder (8 diameters wide, filled 12 high, 310 spheres): frictionless spheres flow out flat
    # (the angle of repose of a frictionless granular material is zero; the fit leaves it at a few
    # degrees, below 6 deg; measured 2.4), spheres with sliding and rolling friction stand in a
    # heap (above 10 deg; measured 16.9 deg, this small heap measures low, see heap_angle)
    test = cal.LiftedCylinder(cylinder_d=8.0, fill_d=12.0, lift_speed=0.1, rest=0.2)
    rough = wdem.ContactModel(ndamp=0.3, tdamp=0.3, fric=1.0, fricr=0.5, rolling="epsd")
    smooth = wdem.ContactModel(ndamp=0.3)
    angles = test.evaluate([rough], MAT, "cpu")
    assert angles[0] > 10.0, angles
    try:
        flat = test.evaluate([smooth], MAT, "cpu")[0]
    except ValueError as exc:  # no slope left at all
        assert "surface points" in str(exc)
    else:
        assert flat < 6.0, flat


class Smooth(cal.Experiment):
    """A synthetic experiment: a smooth function of the parameters, no simulation."""

    def __init__(self, fn, name):
        self.fn, self.name, self.calls = fn, name, []

    def evaluate(self, contacts, material, device="cpu", **options):
        self.calls.append(len(contacts))
        return [self.fn(c) for c in contacts]


@pytest.mark.parametrize("method", ["scipy", "optuna"])
def test_fit_converges_on_a_smooth_objective(method):
    # two targets of a known, smooth response: "angle" = 20 + 10 fric + 30 fricr should reach
    # 32 +- 0.5 and "bounce" = 0.05 (1 - ndamp)^2 should reach 0.0245 +- 5e-4 (ndamp = 0.3); the
    # fit must stop with both targets within tolerance, and each generation evaluates as one call
    if method == "optuna":
        pytest.importorskip("optuna")
    angle = Smooth(lambda c: 20.0 + 10.0 * c.fric + 30.0 * c.fricr, "angle")
    bounce = Smooth(lambda c: 0.05 * (1.0 - c.ndamp) ** 2, "bounce")
    base = wdem.ContactModel(ndamp=0.5, tdamp=0.3, fric=0.5, fricr=0.1, rolling="epsd")
    res = cal.fit({"fric": (0.1, 1.0), "fricr": (0.0, 0.3), "ndamp": (0.0, 0.9)},
                  [cal.Target(angle, 32.0, 0.5), cal.Target(bounce, 0.0245, 5e-4)], base, MAT, method=method,
                  generations=40, population=12, seed=1)
    assert res.converged, (res.best, res.measured)
    assert abs(res.measured["angle"] - 32.0) <= 0.5 and abs(res.measured["bounce"] - 0.0245) <= 5e-4
    assert res.evaluations == len(res.history) == sum(angle.calls) == sum(bounce.calls)
    assert len(angle.calls) == res.generations and max(angle.calls) > 1  # a generation per call
    assert res.contact.fric == res.best["fric"] and res.contact.rolling == "epsd"
    assert np.all(np.diff(res.best_so_far()) <= 0.0)
    pytest.importorskip("matplotlib")
    fig = cal.plot_convergence(res, targets=[cal.Target(angle, 32.0, 0.5)])
    assert len(fig.axes) == 3


def test_fit_rejects_bounds_outside_the_valid_range():
    # every check happens before any experiment runs
    never = Smooth(lambda c: pytest.fail("an experiment ran"), "never")
    base = wdem.ContactModel(ndamp=0.3, fric=0.5)
    target = [cal.Target(never, 1.0, 0.1)]
    for bounds, match in [({"ndamp": (0.0, 1.5)}, "ndamp.*valid range"),
                          ({"fric": (-0.1, 1.0)}, "fric.*valid range"),
                          ({"fricr": (0.3, 0.1)}, "low < high"),
                          ({"gamma": (0.0, math.inf)}, "finite"),
                          ({"colour": (0.0, 1.0)}, "not a numeric parameter"),
                          ({"rolling": (0.0, 1.0)}, "not a numeric parameter"),
                          ({}, "at least one parameter")]:
        with pytest.raises(ValueError, match=match):
            cal.fit(bounds, target, base, MAT)
    with pytest.raises(ValueError, match="method"):
        cal.fit({"fric": (0.1, 0.9)}, target, base, MAT, method="nelder-mead")
    with pytest.raises(ValueError, match="tolerance"):
        cal.Target(never, 1.0, 0.0)
    with pytest.raises(TypeError, match="evaluate"):
        cal.Target(object(), 1.0, 0.1)
    assert never.calls == []


def test_discharge_rate_against_beverloo():
    # a small silo (8 diameters wide, orifice 5 d, fill 14 d high): the steady rate over 10-50% of
    # the fill against Beverloo's correlation with the measured bulk density. Loose: within a
    # factor 0.6-1.6 of C = 0.58, k = 1.5. A silo this small has a short, noisy steady window and
    # walls close to the orifice (the correlation holds for silos wider than about 2.5 D and fills
    # higher than about 2.5 D, Nedderman 1992); the default-size silo is checked against the band
    # in the slow test below
    test = cal.SiloDischarge(silo_d=8.0, orifice_d=5.0, fill_d=14.0, settle=0.2, discharge=0.3, samples=30)
    law = wdem.ContactModel(ndamp=0.3, tdamp=0.3, fric=0.3, fricr=0.01, rolling="epsd")
    rec = test.evaluate_records([law], MAT, "cpu")[0]
    ref = cal.beverloo(rec["bulk_density"], test.orifice_d * test.d, rec["d"])
    assert 0.3 * 2500 < rec["bulk_density"] < 0.75 * 2500
    assert np.all(np.diff(rec["discharged"]) >= -1e-12)
    assert 0.6 * ref < rec["rate"] < 1.6 * ref, (rec["rate"], ref)


@pytest.mark.slow
def test_discharge_rate_in_beverloo_band_default_silo():
    # the default silo (10 d wide, orifice 5 d, fill 16 d): within the Beverloo band between
    # C = 0.55, k = 1.6 and C = 0.65, k = 1.3, widened by 15% for the short steady window of a
    # silo this size (measured 0.1015 kg/s in a band of 0.0997-0.1454 kg/s: 0.90 of C = 0.58,
    # k = 1.5; about 8 s on 2 cores)
    test = cal.SiloDischarge()
    law = wdem.ContactModel(ndamp=0.3, tdamp=0.3, fric=0.3, fricr=0.01, rolling="epsd")
    rec = test.evaluate_records([law], MAT, "cpu")[0]
    lo = cal.beverloo(rec["bulk_density"], test.orifice_d * test.d, rec["d"], c=0.55, k=1.6)
    hi = cal.beverloo(rec["bulk_density"], test.orifice_d * test.d, rec["d"], c=0.65, k=1.3)
    assert 0.85 * lo <= rec["rate"] <= 1.15 * hi, (rec["rate"], lo, hi)


def test_calibrate_repose_example_small(tmp_path):
    # the example at its tiny size (two generations of three candidates, seconds): it reports the
    # evaluations, writes the convergence plot, the heap view, the numbers and (with usd-core) the
    # USD stage of the best heap; the history holds one entry per evaluation with both targets
    import json
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "examples" / "calibrate_repose.py"
    proc = subprocess.run([sys.executable, str(script), "--device", "cpu", "--out", str(tmp_path), "--small"],
                          check=True, capture_output=True, text=True)
    assert "6 evaluations in 2 generations" in proc.stdout, proc.stdout
    assert (tmp_path / "calibrate_repose.png").stat().st_size > 10_000
    assert (tmp_path / "calibrate_repose_heap.png").stat().st_size > 5_000
    res = json.loads((tmp_path / "calibrate_repose.json").read_text())
    assert res["evaluations"] == len(res["history"]) == 6
    for h in res["history"]:
        assert set(h["measured"]) == {"repose angle [deg]", "bounce height [m]"}
        assert 0.3 <= h["params"]["fric"] <= 1.2 and 0.05 <= h["params"]["ndamp"] <= 0.6
        assert math.isfinite(h["loss"])
    try:
        import pxr  # noqa: F401
    except ImportError:
        return
    assert (tmp_path / "calibrate_repose.usdc").stat().st_size > 0
