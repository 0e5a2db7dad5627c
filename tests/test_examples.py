"""The loose-particle application examples (paper section 4) run and produce sane numbers.

Each example runs as a user would run it, in a subprocess with its command-line interface, at a
tiny size; the checks are on the files it writes and on its key quantity. The Beverloo check of
the hopper at its default size is a long run (``--runslow``).
"""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run_example(name: str, out: Path, *args: str) -> dict:
    subprocess.run([sys.executable, str(EXAMPLES / f"{name}.py"), "--device", "cpu", "--out", str(out), *args],
                   check=True, capture_output=True)
    return json.loads((out / f"{name}.json").read_text())


@pytest.mark.slow  # heavy (about 10 s or more on 2 cores); the hopper deck runs in CI in test_lsdyna.py::test_hopper_deck_cli_small
def test_hopper_example_runs(tmp_path):
    # a shallow fill in a narrow silo, briefly settled and discharged: the plot, the USD stage and
    # the numbers are written, the discharged mass is finite, never decreases (spheres that left
    # are deleted, never return) and never exceeds the fill; the bulk density is a packing fraction
    # of a granular fill (0.3-0.75, loose to above random close packing) times the 2500 kg/m^3
    res = run_example("hopper", tmp_path, "--silo", "10", "--height", "10", "--settle", "0.15",
                      "--duration", "0.25")
    assert (tmp_path / "hopper.png").stat().st_size > 10_000
    assert (tmp_path / "hopper.usdc").stat().st_size > 0
    m = np.asarray(res["discharged_kg"])
    assert len(m) == len(res["time_s"]) > 10
    assert np.all(np.isfinite(m)) and m[0] == 0.0
    assert np.all(np.diff(m) >= 0.0)
    assert m[-1] <= res["total_kg"] * (1 + 1e-6)
    assert m[-1] > 0.0  # the orifice opened and something came out
    assert 0.3 * 2500.0 < res["bulk_density"] < 0.75 * 2500.0
    assert res["D_over_d"] == pytest.approx(6.0, rel=0.03)
    assert res["beverloo_low_kg_s"] < res["beverloo_high_kg_s"]


@pytest.mark.slow
def test_hopper_discharge_rate_in_beverloo_band(tmp_path):
    # at the default size (D = 6 d) the steady discharge rate lies between the
    # Beverloo correlation at the band's extremes, C = 0.55, k = 1.6 and C = 0.65, k = 1.3, with
    # the measured bulk density of the fill. The band is the tolerance: it is what the correlation
    # claims for real granular materials. The rate is fitted over the discharge of 10-50% of the
    # fill (past the start-up, before the silo runs low), about 1.7 s of flow, which averages its
    # fluctuations (about 10% over 0.1 s) down to a few %: two seeds gave 0.212 and 0.206 kg/s
    # against a band from 0.191 to 0.267 kg/s.
    res = run_example("hopper", tmp_path, "--no-usd")
    assert res["rate_kg_s"] is not None
    assert res["beverloo_low_kg_s"] <= res["rate_kg_s"] <= res["beverloo_high_kg_s"], res
    m = np.asarray(res["discharged_kg"])
    assert np.all(np.diff(m) >= 0.0) and m[-1] <= res["total_kg"]


@pytest.mark.slow  # heavy (a minute or more on 2 cores); a turning drum runs in CI in test_parts.py::test_two_material_drum_with_per_part_friction
def test_drum_mixer_example_runs(tmp_path):
    # a small bed turned half a revolution: the plot, the USD stage (two prototypes, one per
    # material) and the numbers are written; the Lacey index is finite, within [-0.2, 1.1]
    # (M may dip below 0 or exceed 1 by sampling noise of cells with few spheres), starts near 0
    # (segregated halves whose interface runs along cell faces; cells at the jittered interface and
    # at the free surface give a little apparent mixing) and rises as the bed turns over
    res = run_example("drum_mixer", tmp_path, "--revolutions", "0.5", "--fill", "0.3", "--samples", "12")
    assert (tmp_path / "drum_mixer.png").stat().st_size > 10_000
    usd = tmp_path / "drum_mixer.usdc"
    assert usd.stat().st_size > 0
    m = np.asarray(res["lacey"])
    assert len(m) == 7 and np.all(np.isfinite(m))
    assert np.all((m > -0.2) & (m < 1.1))
    assert m[0] < 0.2
    assert m[-1] > m[0] + 0.05
    assert res["n_clay"] > 0 and res["n"] - res["n_clay"] > 0
    assert math.isclose(res["revolutions"][-1], 0.5, rel_tol=1e-2)
    pytest.importorskip("pxr")
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(usd))
    protos = UsdGeom.PointInstancer(stage.GetPrimAtPath("/World/particles")).GetPrototypesRel().GetTargets()
    assert [p.name for p in protos] == ["foamed_clay", "dry_sand"]


def run_script(name: str, out: Path, *args: str) -> str:
    proc = subprocess.run([sys.executable, str(EXAMPLES / f"{name}.py"), "--device", "cpu", "--out", str(out), *args],
                          check=True, capture_output=True, text=True)
    return proc.stdout


def numbers_after(text: str, label: str) -> list[float]:
    import re

    found = []
    for line in text.splitlines():
        if label in line:
            tail = line.split(label, 1)[1]
            found += [float(x) for x in re.findall(r"[-+]?\d+\.?\d*(?:e[-+]?\d+)?", tail)]
    return found


def test_drop_test_example(tmp_path):
    # paper Fig. 2 at one NDAMP for 1.5 s: bounces happen and stay below the 1 m drop height
    out = run_script("drop_test", tmp_path, "--duration", "1.5", "--ndamp", "0.3")
    assert (tmp_path / "drop_test.png").stat().st_size > 10_000
    h = numbers_after(out, "bounce heights")
    assert h and all(0.0 < x < 1.0 for x in h) and h == sorted(h, reverse=True)


def beam_rows(out: str) -> list[list[float]]:
    """Per discretisation: mid-span deflection, Timoshenko [um], their ratio, Euler-Bernoulli [um]."""
    return [numbers_after(line, "deflection") for line in out.splitlines() if "mid-span deflection" in line]


def test_bonded_beam_example(tmp_path):
    # Fig. 14 at the coarsest level (2 x 2 spheres per section), relaxed to rest (the example's
    # default: four periods of the first bending mode under near-critical global damping).
    # Reference: the simply supported beam under its weight, Timoshenko's mid-span deflection
    # 5 q L^4 / (384 E I) + q L^2 / (8 k G A) (Euler-Bernoulli plus 2.3% of shear at span 10 h).
    # A coarse section is all surface and soft: never stiffer than the continuum (ratio > 0.97,
    # 3% for the sag left after four damped periods) and, at 2 x 2, at most 45% softer (test_bonds'
    # convergence series measured 1.31, 1.10, 1.04 of Timoshenko at 2, 3, 4 spheres per section;
    # measured here 1.29).
    out = run_script("bonded_beam", tmp_path, "--levels", "2")
    assert (tmp_path / "bonded_beam.png").stat().st_size > 10_000
    assert (tmp_path / "bonded_beam_2.usdc").stat().st_size > 0  # the animated USD stage
    rows = beam_rows(out)
    assert len(rows) == 1, out
    mid, timo, ratio, eb = rows[0]
    assert ratio == pytest.approx(mid / timo, rel=2e-3) and timo == pytest.approx(eb * 1.023, rel=2e-3)
    assert 0.97 < ratio < 1.45, ratio


@pytest.mark.slow
def test_bonded_beam_example_converges(tmp_path):
    # The same at 2 x 2 and 3 x 3 spheres per section: the error against Timoshenko falls with
    # refinement and the 3 x 3 beam is within 15% (measured 1.29 and 1.07; test_bonds: 1.10 at
    # 3 x 3 for nu = 0.3, 1.04 at 4 x 4 and 0.997 at 6 x 6).
    out = run_script("bonded_beam", tmp_path, "--levels", "2", "3")
    rows = beam_rows(out)
    assert len(rows) == 2, out
    (mid2, timo2, ratio2, eb2), (mid3, timo3, ratio3, eb3) = rows
    assert abs(ratio3 - 1.0) < abs(ratio2 - 1.0), (ratio2, ratio3)
    assert abs(ratio3 - 1.0) < 0.15, ratio3
    assert mid3 > 0.97 * timo3, (mid3, timo3)


def cylinder_reports(out: str) -> list[tuple[float, float, float, float]]:
    """(time [ms], bonds broken, spheres less than half bonded, platen force [kN]) per report."""
    rows = [numbers_after(line, "t =") for line in out.splitlines() if line.startswith("t = ")]
    return [tuple(r[:4]) for r in rows]


def test_concrete_cylinder_example(tmp_path):
    # Fig. 15 for the first 0.01 ms: the packing, bonds and stepping run. The platen starts 0.02 mm
    # above the cylinder and moves at 1 mm/ms, so it touches nothing before t = 0.02 ms: its force
    # is exactly 0 and the bonded body, at rest under gravity (strain ~1e-8, far below the failure
    # strain of its fracture energy), keeps every bond.
    out = run_script("concrete_cylinder", tmp_path, "--duration", "0.01")
    assert (tmp_path / "concrete_cylinder.png").stat().st_size > 10_000
    assert (tmp_path / "concrete_cylinder.usdc").stat().st_size > 0  # the animated USD stage
    rows = cylinder_reports(out)
    assert len(rows) == 6 and rows[-1][0] == pytest.approx(0.01, rel=0.01), out
    assert all(broken == 0 and weak == 0 and force == 0 for _, broken, weak, force in rows), rows


@pytest.mark.slow
def test_concrete_cylinder_breaks_under_compression(tmp_path):
    # Fig. 15 at the example's default 0.12 ms (0.1 ms of compression after contact at 0.02 ms):
    # the platen pushes 0.1 mm into the 100 mm cylinder, a mean strain of 1e-3 (the impact stress
    # rho c v = 8.5 MPa at its face, strain v / c = 2.8e-4), several times the failure strain of
    # concrete in tension (~1e-4, what the 100 J/m^2 fracture energy gives): bonds must break,
    # the broken count never decreases (a bond breaks once) and the platen presses (force > 0).
    out = run_script("concrete_cylinder", tmp_path)
    rows = cylinder_reports(out)
    assert len(rows) == 6, out
    broken = [b for _, b, _, _ in rows]
    assert broken[-1] > 0, rows
    assert broken == sorted(broken), rows
    assert rows[-1][3] > 0.0, rows


@pytest.mark.slow  # heavy (a minute or more on 2 cores); pre-cracked fracture runs in CI in test_bonds.py::test_precrack_no_bond_crosses_and_fracture_starts_at_tip
def test_precrack_glass_example(tmp_path):
    # Fig. 16 for 0.01 ms: the pre-cracked plate pulled apart breaks bonds
    out = run_script("precrack_glass", tmp_path, "--duration", "0.01")
    assert (tmp_path / "precrack_glass.png").stat().st_size > 10_000
    assert (tmp_path / "precrack_glass.usdc").stat().st_size > 0  # the animated USD stage
    assert numbers_after(out, "ms:")[-3] > 0  # bonds broken at the last report


def test_pack_shapes_example(tmp_path):
    # the packing example at half size: overlaps and protrusions within the packing's guarantees
    out = run_script("pack_shapes", tmp_path, "--scale", "0.5")
    assert (tmp_path / "pack_shapes.png").stat().st_size > 10_000
    for body in ("cylinder", "torus"):
        assert (tmp_path / f"pack_{body}.npz").exists()
        assert (tmp_path / f"pack_{body}.usdc").stat().st_size > 0  # the packing and its body as USD
    assert all(x <= 1e-3 for x in numbers_after(out, "deepest overlap")[:1])
    for line in out.splitlines():
        if "protrusion" in line:
            assert float(line.split("protrusion")[1].split()[0]) <= 1e-2


def test_usd_export_example(tmp_path):
    # a small pour written as USD, VTK and a PNG; the final kinetic energy is finite
    out = run_script("usd_export", tmp_path, "--n", "100", "--duration", "0.1")
    for f in ("pour.usdc", "pour.png", "pour_vtk/particles.pvd"):
        assert (tmp_path / f).stat().st_size > 0
    assert math.isfinite(numbers_after(out, "kinetic energy")[0])
