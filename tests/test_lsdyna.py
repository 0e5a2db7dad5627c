"""LS-DYNA keyword decks in and out (wdem.lsdyna).

References: the cards printed in Karajan et al. (the paper), sections 2.1-2.4, whose values each
parse exactly (the OCR of the paper lost the column alignment and commented out some data
lines: here the same values stand in the fields of the LS-DYNA Keyword User's Manual's fixed
format); the manual's format rules (fixed, long and free format, *INCLUDE, *PARAMETER); and the
original scene for the round trip, where the check is bitwise equality (floats are written with
the shortest repr that reads back exactly, so any difference is a bug, not round-off).
"""

import importlib
import math
import random
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import wdem
from wdem.lsdyna import DeckError, read_deck, write_deck
from wdem.lsdyna.keywords import LAYOUTS
from wdem.lsdyna.parser import read_fields, tokenize

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
sys.path.insert(0, str(EXAMPLES))

PAPER_PARTICLES = """\
*KEYWORD
*PART
$#-----1-----2-----3-----4-----5-----6-----7-----8
$#  TITLE
Spherical Particles
$#     PID     SECID       MID     EOSID      HGID      GRAV    ADPOPT      TMID
        42        42        42         0         0         0         0         0
*SECTION_SOLID
$#   SECID    ELFORM       AET
        42         0         0
*MAT_ELASTIC
$#     MID        RO         E        PR
        42  7.830e03  2.070e11       0.3
*ELEMENT_DISCRETE_SPHERE_VOLUME
$#   NID     PID            MASS         INERTIA           RADII
   30001      42        570.2710        6036.748            5.14
   30002      42        399.0092        3328.938            4.57
   30003      42        139.1240         575.004            3.21
*NODE
$#   NID               X               Y               Z      TC      RC
   30001          -29.00           -26.8             8.7       0       0
   30002          -21.00           -24.8            18.2       0       0
   30003          -27.00           -14.7            21.2       0       0
"""
PAPER_CONTROL = """\
*CONTROL_DISCRETE_ELEMENT
$#-----1-----2-----3-----4-----5-----6-----7-----8
$#   NDAMP     TDAMP      Fric     FricR     NormK    ShearK       CAP     MXNSC
     0.700     0.400      0.41     0.001      0.01    0.0029         0         0
$#   Gamma    CAPVOL    CAPANG
      26.4      0.66      10.0
"""
PAPER_COUPLING = """\
*DEFINE_DE_TO_SURFACE_COUPLING
$#   SLAVE    MASTER     STYPE     MTYPE
        42         1         3         1
$#   FricS     FricD      DAMP     BSORT      LCVx      LCVy      LCVz
       0.5      0.01       0.2       100         0         0         0
"""
PAPER_BOND1 = """\
*DEFINE_DE_BOND
$#     SID     STYPE    BDFORM       DIM
        42         0         1         3
$#     PBN       PBS     PBN_S     PBS_S       SFA     ALPHA    MAXGAP
       1.0       1.0     0.285     0.013       1.0       0.2    1.0E-4
"""
PAPER_BOND2 = """\
*DEFINE_DE_BOND
$#     SID     STYPE    BDFORM       DIM
        42         0         2         3
$#  PBK_SF    PBS_SF    FENRGK    FENRGS     BONDR     ALPHA
       1.0       1.0     0.285     0.013      3.75       0.0
$#  PRECRK    CKTYPE
        12         1
"""
# a shell part 1 (a wall) and 12 (a pre-crack), and node set 42 of the three spheres
SHELLS = """\
*SECTION_SHELL
         2
       1.0
*MAT_RIGID
         1       1.0       1.0       0.3
*PART
wall
         1         2         1
*PART
crack
        12         2         1
*NODE
       1           -50.0           -50.0             0.0
       2            50.0           -50.0             0.0
       3            50.0            50.0             0.0
       4           -50.0            50.0             0.0
       5           -40.0           -20.0            -5.0
       6           -10.0           -20.0            -5.0
       7           -10.0           -20.0            40.0
*ELEMENT_SHELL
       1       1       1       2       3       4
       2      12       5       6       7       7
*SET_NODE_LIST
        42
     30001     30002     30003
"""


def deck(tmp_path, text: str, name: str = "deck.k") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def first_block(tmp_path, text: str, keyword: str):
    return next(b for b in tokenize(deck(tmp_path, text)).blocks if b.keyword == keyword)


# ------------------------------------------------------------------ each card of the paper
def test_paper_part_card(tmp_path):
    blk = first_block(tmp_path, PAPER_PARTICLES, "PART")
    assert blk.text(0).strip() == "Spherical Particles"
    v = read_fields(blk, [1], LAYOUTS["PART"][1], {})
    assert [int(v[k][0]) for k in ("PID", "SECID", "MID", "EOSID", "HGID", "GRAV", "ADPOPT", "TMID")] == \
        [42, 42, 42, 0, 0, 0, 0, 0]
    scene = read_deck(deck(tmp_path, PAPER_PARTICLES)).scene
    assert [m.name for m in scene.materials] == ["Spherical Particles"]


def test_paper_section_solid_card(tmp_path):
    v = read_fields(first_block(tmp_path, PAPER_PARTICLES, "SECTION_SOLID"), [0], LAYOUTS["SECTION_SOLID"][0], {})
    assert (int(v["SECID"][0]), int(v["ELFORM"][0]), int(v["AET"][0])) == (42, 0, 0)


def test_paper_mat_elastic_card(tmp_path):
    v = read_fields(first_block(tmp_path, PAPER_PARTICLES, "MAT_ELASTIC"), [0], LAYOUTS["MAT_ELASTIC"][0], {})
    assert (int(v["MID"][0]), v["RO"][0], v["E"][0], v["PR"][0]) == (42, 7830.0, 2.07e11, 0.3)
    m = read_deck(deck(tmp_path, PAPER_PARTICLES)).scene.materials[0]
    assert (m.density, m.youngs_modulus, m.poisson_ratio) == (7830.0, 2.07e11, 0.3)


def test_paper_element_discrete_sphere_volume_card(tmp_path):
    blk = first_block(tmp_path, PAPER_PARTICLES, "ELEMENT_DISCRETE_SPHERE_VOLUME")
    v = read_fields(blk, [0, 1, 2], LAYOUTS["ELEMENT_DISCRETE_SPHERE"][0], {})
    assert v["NID"].tolist() == [30001, 30002, 30003] and v["PID"].tolist() == [42, 42, 42]
    assert v["MASS"].tolist() == [570.2710, 399.0092, 139.1240]
    assert v["INERTIA"].tolist() == [6036.748, 3328.938, 575.004]
    assert v["RADIUS"].tolist() == [5.14, 4.57, 3.21]
    # the _VOLUME form: mass and inertia given for density 1, scaled by RO (paper 2.1)
    s = read_deck(deck(tmp_path, PAPER_PARTICLES)).scene.sphere_arrays()
    assert s["mass"].tolist() == [570.2710 * 7830.0, 399.0092 * 7830.0, 139.1240 * 7830.0]
    assert s["inertia"].tolist() == [6036.748 * 7830.0, 3328.938 * 7830.0, 575.004 * 7830.0]
    assert s["radius"].tolist() == [5.14, 4.57, 3.21]


def test_paper_node_card(tmp_path):
    v = read_fields(first_block(tmp_path, PAPER_PARTICLES, "NODE"), [0, 1, 2], LAYOUTS["NODE"][0], {})
    assert v["NID"].tolist() == [30001, 30002, 30003]
    assert np.stack([v["X"], v["Y"], v["Z"]], 1).tolist() == [[-29.0, -26.8, 8.7], [-21.0, -24.8, 18.2],
                                                             [-27.0, -14.7, 21.2]]
    assert v["TC"].tolist() == [0, 0, 0] and v["RC"].tolist() == [0, 0, 0]
    s = read_deck(deck(tmp_path, PAPER_PARTICLES)).scene.sphere_arrays()
    assert s["position"].tolist() == [[-29.0, -26.8, 8.7], [-21.0, -24.8, 18.2], [-27.0, -14.7, 21.2]]
    assert not s["fixed"].any()


def test_paper_control_discrete_element_both_cards(tmp_path):
    blk = first_block(tmp_path, PAPER_CONTROL, "CONTROL_DISCRETE_ELEMENT")
    c1 = read_fields(blk, [0], LAYOUTS["CONTROL_DISCRETE_ELEMENT"][0], {})
    c2 = read_fields(blk, [1], LAYOUTS["CONTROL_DISCRETE_ELEMENT"][1], {})
    assert [c1[k][0] for k in ("NDAMP", "TDAMP", "FRIC", "FRICR", "NORMK", "SHEARK", "CAP", "MXNSC")] == \
        [0.7, 0.4, 0.41, 0.001, 0.01, 0.0029, 0, 0]
    assert [c2[k][0] for k in ("GAMMA", "CAPVOL", "CAPANG")] == [26.4, 0.66, 10.0]
    law = read_deck(deck(tmp_path, PAPER_PARTICLES + PAPER_CONTROL)).scene.contact
    assert (law.ndamp, law.tdamp, law.fric, law.fricr, law.normk, law.sheark, law.cap, law.mxnsc) == \
        (0.7, 0.4, 0.41, 0.001, 0.01, 0.0029, 0, 0)
    assert (law.gamma, law.capvol, law.capang) == (26.4, 0.66, 10.0)


def test_paper_de_to_surface_coupling_card(tmp_path):
    blk = first_block(tmp_path, PAPER_COUPLING, "DEFINE_DE_TO_SURFACE_COUPLING")
    lay = LAYOUTS["DEFINE_DE_TO_SURFACE_COUPLING"]
    c1, c2 = read_fields(blk, [0], lay[0], {}), read_fields(blk, [1], lay[1], {})
    assert [int(c1[k][0]) for k in ("SLAVE", "MASTER", "STYPE", "MTYPE")] == [42, 1, 3, 1]
    assert [c2[k][0] for k in ("FRICS", "FRICD", "DAMP", "BSORT", "LCVX", "LCVY", "LCVZ")] == \
        [0.5, 0.01, 0.2, 100, 0, 0, 0]
    scene = read_deck(deck(tmp_path, PAPER_PARTICLES + SHELLS + PAPER_COUPLING)).scene
    (wall,) = scene.meshes
    cp = wall.coupling
    assert (cp.fric_s, cp.fric_d, cp.damp, cp.bsort, cp.belt_velocity) == (0.5, 0.01, 0.2, 100, None)
    assert cp.spheres == (scene.materials[0],)  # STYPE 3: the spheres of part 42
    assert wall.vertices.shape == (4, 3) and wall.faces.shape == (2, 3)  # the quad as two triangles


def test_paper_de_bond_bdform1_card(tmp_path):
    blk = first_block(tmp_path, PAPER_BOND1, "DEFINE_DE_BOND")
    assert [int(read_fields(blk, [0], LAYOUTS["DEFINE_DE_BOND"][0], {})[k][0])
            for k in ("SID", "STYPE", "BDFORM", "DIM")] == [42, 0, 1, 3]
    scene = read_deck(deck(tmp_path, PAPER_PARTICLES + SHELLS + PAPER_BOND1)).scene
    ids, model, dim, volume = scene.bonds[0]
    assert ids.tolist() == [0, 1, 2] and dim == 3 and volume is None
    assert (model.pbn, model.pbs, model.pbn_s, model.pbs_s, model.sfa, model.alpha, model.maxgap) == \
        (1.0, 1.0, 0.285, 0.013, 1.0, 0.2, 1.0e-4)


def test_paper_de_bond_bdform2_card(tmp_path):
    scene = read_deck(deck(tmp_path, PAPER_PARTICLES + SHELLS + PAPER_BOND2)).scene
    ids, model, dim, _ = scene.bonds[0]
    assert isinstance(model, wdem.ElasticBond) and ids.tolist() == [0, 1, 2] and dim == 3
    assert (model.pbk_sf, model.pbs_sf, model.fenrgk, model.fenrgs, model.bondr, model.alpha) == \
        (1.0, 1.0, 0.285, 0.013, 3.75, 0.0)
    v, f = model.precrack  # PRECRK 12, CKTYPE 1: the shell of part 12 (a degenerate quad: one triangle)
    assert v.tolist() == [[-40.0, -20.0, -5.0], [-10.0, -20.0, -5.0], [-10.0, -20.0, 40.0]] and f.tolist() == [[0, 1, 2]]
    assert not scene.meshes  # a pre-crack is no wall


# ------------------------------------------------------------------ formats
def test_long_free_parameters_include_title(tmp_path):
    sub = tmp_path / "parts"
    sub.mkdir()
    (sub / "mat.k").write_text("*MAT_ELASTIC_TITLE\nsteel\n1,&rho,-&negE,0.3\n*INCLUDE\nnodes.k\n")
    (sub / "nodes.k").write_text("*NODE +\n" + f"{1:>20}{'1.5':>20}{'2.0-1':>20}{'&z0':>20}\n"
                                 "*END\n*NODE\nthis is never read\n")
    text = """$ a comment
*KEYWORD
*TITLE
long, free, parameters
*PARAMETER
R rho     7.8e-6    R negE    -210.0
*PARAMETER_EXPRESSION
R z0      2*rho*1e6 + 0.4
*INCLUDE
parts/mat.k
*SECTION_SOLID
1
*PART
grains
1,1,1
*ELEMENT_DISCRETE_SPHERE
       1       1                                             0.5
*END
"""
    d = read_deck(deck(tmp_path, text))
    assert d.title == "long, free, parameters"
    s = d.scene.sphere_arrays()
    assert s["position"].tolist() == [[1.5, 0.2, 2 * 7.8e-6 * 1e6 + 0.4]]  # Fortran exponent 2.0-1 = 0.2
    m = d.scene.materials[0]
    assert (m.density, m.youngs_modulus, m.name) == (7.8e-6, 210.0, "grains")
    assert s["mass"][0] == pytest.approx(4 / 3 * math.pi * 0.125 * 7.8e-6, rel=1e-15)  # blank MASS: eq. 1


def _node_sphere_deck(rows_node, rows_sphere) -> str:
    return ("*KEYWORD\n*SECTION_SOLID\n1\n*MAT_ELASTIC\n1,2500.0,1.0e7,0.3\n*PART\ngrains\n1,1,1\n*NODE\n"
            + "\n".join(rows_node) + "\n*ELEMENT_DISCRETE_SPHERE\n" + "\n".join(rows_sphere) + "\n*END\n")


def test_large_free_format_blocks_read_as_fixed_format(tmp_path):
    # 300 comma cards per block (above the size read in one numpy parse): the same values as the
    # fixed-format cards with those numbers (written with repr, so they read back exactly), with
    # trailing fields left out (TC, RC, and the sphere's INERTIA, RADIUS given: all of one card
    # count); then irregular blocks (a blank entry, a Fortran exponent, a parameter) read the
    # same per line, and a bad field names its own line
    rng = np.random.default_rng(3)
    n = 300
    x = np.round(rng.uniform(-1, 1, (n, 3)), 10)  # repr within the 16 columns of a fixed field
    r = np.round(rng.uniform(0.001, 0.002, n), 10)
    xl, rl = x.tolist(), r.tolist()  # Python floats: repr is the shortest exact decimal
    free_n = [f"{i + 1},{a!r},{b!r},{c!r}" for i, (a, b, c) in enumerate(xl)]
    free_s = [f"{i + 1}, 1 ,0.0,\t0.0,{q!r}" for i, q in enumerate(rl)]
    fixed_n = [f"{i + 1:8d}{a!r:>16}{b!r:>16}{c!r:>16}" for i, (a, b, c) in enumerate(xl)]
    fixed_s = [f"{i + 1:8d}{1:8d}{'0.0':>16}{'0.0':>16}{q!r:>16}" for i, q in enumerate(rl)]
    s_free = read_deck(deck(tmp_path, _node_sphere_deck(free_n, free_s), "free.k")).scene.sphere_arrays()
    assert s_free["position"].tolist() == x.tolist() and s_free["radius"].tolist() == r.tolist()
    s_fix = read_deck(deck(tmp_path, _node_sphere_deck(fixed_n, fixed_s), "fixed.k")).scene.sphere_arrays()
    assert all(np.array_equal(s_free[k], s_fix[k]) for k in ("position", "radius", "mass", "inertia"))
    irregular = list(free_n)
    irregular[5] = f"6,{xl[5][0]!r},,{xl[5][2]!r}"  # a blank Y: the default 0
    irregular[7] = "8,1.5-1,0.0,0.0"  # Fortran exponent: 0.15
    pos = read_deck(deck(tmp_path, _node_sphere_deck(irregular, free_s), "irr.k")).scene.sphere_arrays()["position"]
    assert pos[5].tolist() == [x[5, 0], 0.0, x[5, 2]] and pos[7].tolist() == [0.15, 0.0, 0.0]
    assert pos[8:].tolist() == x[8:].tolist()
    bad = list(free_n)
    bad[200] = "201,0.1,0.2,0.3x"
    with pytest.raises(DeckError, match=r"Z = '0.3x' is not a number") as err:
        read_deck(deck(tmp_path, _node_sphere_deck(bad, free_s), "bad.k"))
    assert err.value.line == 9 + 201  # the *NODE keyword is line 9
    bad[200] = "201,0.1,1e999,0.3"
    with pytest.raises(DeckError, match="not finite") as err:
        read_deck(deck(tmp_path, _node_sphere_deck(bad, free_s), "inf.k"))
    assert err.value.line == 210


def test_keyword_long_option_and_skipped_warning(tmp_path):
    text = "*KEYWORD LONG=Y\n*SECTION_SOLID\n" + f"{1:>20}\n*MAT_ELASTIC\n{1:>20}{'1000.0':>20}{'1e6':>20}{'0.25':>20}\n" \
           "*PART\n\n" + f"{1:>20}{1:>20}{1:>20}\n*DAMPING_PART_STIFFNESS\n1,0.1\n"
    with pytest.warns(UserWarning, match=r"DAMPING_PART_STIFFNESS \(.*deck.k:9\)"):
        d = read_deck(deck(tmp_path, text))
    assert [(s.keyword, s.line) for s in d.skipped] == [("DAMPING_PART_STIFFNESS", 9)]
    assert d.scene.materials[0].density == 1000.0


# ------------------------------------------------------------------ errors
BASE = PAPER_PARTICLES + PAPER_CONTROL


@pytest.mark.parametrize("mutate, line, match", [
    (lambda t: t.replace("8.7       0       0\n", "8.7       0       0   99\n"), 21, r"wide"),  # field too wide
    (lambda t: t + "*DEFINE_DE_BOND\n        42         0         1         3\n", 30, r"missing card 2"),
    (lambda t: t.replace("7.830e03", "7.83xe03"), 13, r"RO = '7.83xe03' is not a number"),
    (lambda t: t.replace("   30003      42 ", "   30004      42 "), 18, r"node 30004"),
    (lambda t: t.replace("   30003      42 ", "   30003       7 "), 18, r"part 7 is not defined"),
    (lambda t: t + "*LOAD_BODY_Z\n         5\n", 31, r"curve 5 is not defined"),
    (lambda t: t.replace("   30003          -27.00", "   30002          -27.00"), 23, r"duplicate id: node 30002"),
    (lambda t: t + "*PART\nagain\n        42        42        42\n", 32, r"duplicate id: part 42"),
    (lambda t: t.replace("        42        42        42         0         0         0         0         0",
                         "        42        42        42         5"), 7, r"EOSID = 5: wdem cannot honour"),
])
def test_bad_decks_name_file_and_line(tmp_path, mutate, line, match):
    # each a DeckError naming the file and the line of the offending card
    p = deck(tmp_path, mutate(BASE))
    with pytest.raises(DeckError, match=match) as err:
        read_deck(p)
    assert err.value.file == str(p) and err.value.line == line, str(err.value)


def test_include_cycle_and_missing_include(tmp_path):
    deck(tmp_path, "*INCLUDE\nb.k\n", "a.k")
    b = deck(tmp_path, "*KEYWORD\n*INCLUDE\na.k\n", "b.k")
    with pytest.raises(DeckError, match="cycle") as err:
        read_deck(tmp_path / "a.k")
    assert (err.value.file, err.value.line) == (str(b), 3)
    a = deck(tmp_path, "*KEYWORD\n\n*INCLUDE\nnot_there.k\n", "c.k")
    with pytest.raises(DeckError, match="not_there.k") as err:
        read_deck(a)
    assert (err.value.file, err.value.line) == (str(a), 4)


def test_fuzzed_decks_raise_only_deck_errors(tmp_path):
    # random edits of a valid deck with every kind of card: read_deck either reads it or raises
    # DeckError (warnings allowed), never another exception
    hypothesis = pytest.importorskip("hypothesis")
    from hypothesis import HealthCheck, given, settings, strategies as st

    base = (BASE + SHELLS + PAPER_COUPLING + PAPER_BOND2 + "*DEFINE_CURVE\n1\n0.0,1.0\n1.0,1.0\n*LOAD_BODY_Z\n1,9.81\n"
            "*BOUNDARY_PRESCRIBED_MOTION_RIGID\n1,3,0,1,-1.0\n*CONTROL_TERMINATION\n1.0\n"
            "*DATABASE_BINARY_D3PLOT\n0.1\n")
    lines = base.splitlines()
    alphabet = "0123456789.,-+eE*$& _AZx\t"
    path = tmp_path / "fuzz.k"

    @settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
    @given(st.lists(st.tuples(st.integers(0, 3), st.integers(0, 10**6), st.integers(0, 10**6),
                              st.sampled_from(alphabet)), min_size=1, max_size=4))
    def check(edits):
        out = list(lines)
        for op, i, j, ch in edits:
            k = i % len(out)
            if op == 0:  # replace a character
                s = out[k]
                out[k] = s[:j % (len(s) + 1)] + ch + s[j % (len(s) + 1) + 1:]
            elif op == 1:  # insert a character
                s = out[k]
                out[k] = s[:j % (len(s) + 1)] + ch + s[j % (len(s) + 1):]
            elif op == 2:  # delete a line
                del out[k]
                if not out:
                    out = ["*KEYWORD"]
            else:  # duplicate a line elsewhere
                out.insert(j % (len(out) + 1), out[k])
        path.write_text("\n".join(out) + "\n")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                read_deck(path)
            except DeckError:
                pass

    check()


# ------------------------------------------------------------------ round trip
def _cases():
    return {
        "drop_test": lambda m: m.make_scene(0.3),
        "bonded_beam": lambda m: m.make_scene(2),
        "hopper": lambda m: m.make_scene(10, 6, 10, 0.002),
        "conveyor": lambda m: m.make_scene(1.0),
        "drum_mixer": lambda m: m.make_scene(math.sqrt(0.05 * 9.81 * m.DRUM_R), 0.001, 0.3, fric=(0.3, 0.5)),
        "funnel_study": lambda m: m.make_scene("wet_sand", 2),
        "precrack_glass": lambda m: m.make_scene(1.0, False),
        "usd_export": lambda m: (m.pour_scene(60), {}),
        "force_chains": lambda m: m.make_scene(5, 25000.0),
        "concrete_cylinder": lambda m: m.make_scene(),
    }


def _round_trip(tmp_path, name):
    mod = importlib.import_module(name)
    scene, options = _cases()[name](mod)
    d = read_deck(write_deck(scene, tmp_path / f"{name}.k", end_time=1.0, output_interval=0.1, **options))
    assert d.build_options == options and d.end_time == 1.0 and d.output_interval == 0.1 and not d.skipped
    runs = []
    for s, o in ((scene, options), (d.scene, d.build_options)):
        sim = s.build(device="cpu", **o)
        sim.step(200)
        runs.append((sim.positions(), sim.velocities(), sim.count))
    assert runs[0][2] == runs[1][2] > 0
    assert np.array_equal(runs[0][0], runs[1][0]) and np.array_equal(runs[0][1], runs[1][1])


@pytest.mark.parametrize("name", [n for n in _cases() if n != "concrete_cylinder"])
def test_round_trip_of_example_scenes_is_bitwise(tmp_path, name):
    # every example scene (pack_shapes builds none): write_deck, read_deck, 200 CPU steps each
    _round_trip(tmp_path, name)


@pytest.mark.slow
def test_round_trip_concrete_cylinder(tmp_path):
    _round_trip(tmp_path, "concrete_cylinder")  # an 11,000-sphere packing: 40 s


def test_write_deck_refuses_what_no_keyword_expresses(tmp_path):
    scene = wdem.Scene(contact=wdem.HertzMindlin(restitution=0.5, fric=0.3))
    scene.add_spheres([[0, 0, 0]], 0.1, wdem.Material(1000.0, 1e7, 0.3))
    with pytest.raises(DeckError, match="HertzMindlin has no LS-DYNA keyword"):
        write_deck(scene, tmp_path / "h.k")
    scene = wdem.Scene()
    scene.add_spheres([[0, 0, 0]], 0.1, wdem.Material(1000.0, 1e7, 0.3))
    scene.add_mesh((np.eye(3), np.array([[0, 1, 2]])), motion=wdem.RigidMotion(function=lambda t: ((0, 0, 0), 0.0)))
    with pytest.raises(DeckError, match="Python callable"):
        write_deck(scene, tmp_path / "f.k")


# ------------------------------------------------------------------ deck examples, command line
def _cli(deck_path: Path, out: Path, *args: str) -> None:
    subprocess.run([sys.executable, "-m", "wdem.lsdyna", str(deck_path), "--device", "cpu", "--out", str(out), *args],
                   check=True, capture_output=True)


def _frames(out: Path, stem: str):
    import meshio

    pvd = (out / f"{stem}_vtk" / "particles.pvd").read_text()
    import re

    entries = re.findall(r'timestep="([^"]+)"[^>]*file="([^"]+)"', pvd)
    for t, f in entries:
        yield float(t), meshio.read(out / f"{stem}_vtk" / f)


def test_drop_deck_cli_free_fall(tmp_path):
    # the Fig. 2 deck through the command line for 0.2 s, before the first touch-down (0.43 s):
    # the sphere's height follows 1.1 m - g t^2 / 2 to within the integrator's first-order start
    # (velocities at half steps: g t dt) plus float32 resolution (2e-6 m); the fixed sphere stays at
    # the origin; a frame at every 2 ms of the deck's *DATABASE_BINARY_D3PLOT
    dt = read_deck(EXAMPLES / "decks" / "drop_test.k").build_options["dt"]
    _cli(EXAMPLES / "decks" / "drop_test.k", tmp_path, "--end-time", "0.2", "--no-usd")
    frames = list(_frames(tmp_path, "drop_test"))
    total, every = round(0.2 / dt), round(0.002 / dt)
    assert len(frames) == total // every + 1 + (total % every != 0)  # the interval's frames and the final one
    for t, m in frames[::10]:
        z = m.points[:, 2]
        assert z[0] == 0.0 and z[1] == pytest.approx(1.1 - 0.5 * 9.81 * t**2, abs=9.81 * t * dt + 2e-6)
    _check_d3plot_against_vtk(tmp_path, "drop_test")


def _check_d3plot_against_vtk(out: Path, stem: str) -> None:
    # the d3plot of the same run, read back by lasso-python's own reader: one state per VTK frame,
    # with the frame's time, centres and velocities to float32 (the d3plot's word size: the VTK
    # centres are float64, so they are rounded to float32 before the exact comparison); a node per
    # sphere id (id + 1), matched by the VTK frame's ids (deleted spheres are absent there)
    pytest.importorskip("lasso")
    from lasso.dyna import ArrayType, D3plot

    frames = list(_frames(out, stem))
    d = D3plot(str(out / f"{stem}_d3plot" / "d3plot"))
    times = d.arrays[ArrayType.global_timesteps]
    coords, vel = d.arrays[ArrayType.node_displacement], d.arrays[ArrayType.node_velocity]
    nodes = d.arrays[ArrayType.node_ids]
    assert len(times) == len(frames) > 1
    for s, (t, m) in enumerate(frames):
        assert times[s] == np.float32(t)
        k = np.searchsorted(nodes, np.asarray(m.point_data["id"]) + 1)
        assert np.array_equal(nodes[k], np.asarray(m.point_data["id"]) + 1)
        assert np.array_equal(coords[s, k], m.points.astype(np.float32))
        assert np.array_equal(vel[s, k], m.point_data["velocity"])


def test_d3plot_writer_as_run_output(tmp_path):
    # Simulation.run(output=D3plotWriter): the states lasso reads back are the centres and
    # velocities the simulation had at each output step (recorded alongside), to float32
    lasso = pytest.importorskip("lasso.dyna")
    from wdem.io import D3plotWriter

    scene = read_deck(deck(tmp_path, PAPER_PARTICLES)).scene
    scene.gravity = (0.0, 0.0, -9.81)
    sim = scene.build(device="cpu")
    seen = []
    writer = D3plotWriter(tmp_path / "run", prefix="spheres")

    class Both:
        @staticmethod
        def write_frame(s):
            writer.write_frame(s)
            seen.append((s.time, s.positions().astype(np.float32), s.velocities().astype(np.float32)))

    with writer:
        sim.run(10 * sim.dt, output=Both, output_every=5)
    d = lasso.D3plot(str(writer.path))
    A = lasso.ArrayType
    assert writer.path == tmp_path / "run" / "spheres" and len(seen) == writer.frames >= 2
    assert d.arrays[A.node_ids].tolist() == [1, 2, 3]
    for s, (t, x, v) in enumerate(seen):
        assert d.arrays[A.global_timesteps][s] == np.float32(t)
        assert np.array_equal(d.arrays[A.node_displacement][s], x)
        assert np.array_equal(d.arrays[A.node_velocity][s], v)
    assert not np.array_equal(seen[0][1], seen[-1][1])  # the spheres fell: the states differ


def test_d3plot_writer_rejects_bad_frames_and_names_the_extra(tmp_path, monkeypatch):
    pytest.importorskip("lasso")
    from wdem.io import D3plotWriter

    w = D3plotWriter(tmp_path)
    w.write(1.0, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="increasing time"):
        w.write(0.5, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="distinct ids"):
        w.write(2.0, np.zeros((2, 3)), ids=[3, 3])
    monkeypatch.setitem(sys.modules, "lasso.dyna", None)
    with pytest.raises(ImportError, match=r'pip install "wdem\[lsdyna\]"'):
        D3plotWriter(tmp_path)


def _apexes(zs):
    g = np.asarray(zs)
    return [g[k] for k in range(1, len(g) - 1) if g[k - 1] < g[k] >= g[k + 1] and g[k] > 1e-6]


@pytest.mark.slow
def test_drop_deck_cli_bounce_heights(tmp_path):
    # the deck gives the Python example's bounce heights (the same scene: equal to 1e-12) and
    # passes that example's check (bounces below 1 m, decreasing)
    import drop_test

    _cli(EXAMPLES / "decks" / "drop_test.k", tmp_path, "--no-usd")
    gap = [m.points[1, 2] - 2 * drop_test.R for _, m in _frames(tmp_path, "drop_test")]
    _, ref = drop_test.drop(0.3, "cpu", 2.0)
    h, h_ref = _apexes(gap), _apexes(ref)
    assert len(h) >= 3 and h == sorted(h, reverse=True) and all(0.0 < x < 1.0 for x in h)
    np.testing.assert_allclose(h[:3], h_ref[:3], rtol=1e-12)


def _beam_ratio(out: Path, n: int) -> float:
    import bonded_beam as ex

    x, d, n_len, span = ex.lattice(n)
    (t, m), = list(_frames(out, "bonded_beam"))[-1:]
    u = m.points[: len(x)] - x
    ends = np.isclose(x[:, 2], 0.0) & (np.isclose(x[:, 0], 0.0) | np.isclose(x[:, 0], span))
    cols = np.round(x[:, 0] / d).astype(int)
    axis = -(np.bincount(cols, u[:, 2], minlength=n_len) / np.bincount(cols, minlength=n_len) - u[ends, 2].mean())
    rho = ex.RHO  # the lattice's bulk density is within 1e-3 of RHO for the ratio's purpose
    q = rho * ex.G * ex.H * ex.H
    timo = float(ex.timoshenko(np.array([span / 2]), span, q, ex.H**4 / 12.0, ex.H * ex.H)[0])
    return axis[(n_len - 1) // 2] / timo


def test_bonded_beam_deck_cli_small(tmp_path):
    # Fig. 14 at 2 x 2 spheres per section for 1 ms through the command line (the example's
    # quick test): the mid-span deflection is finite and of the order of beam theory (ratio in (0, 2))
    from decks import make_decks

    p = make_decks.bonded_beam(tmp_path, n=2)
    _cli(p, tmp_path, "--end-time", "1.0", "--no-usd")
    assert 0.0 < _beam_ratio(tmp_path, 2) < 2.0


@pytest.mark.slow
def test_bonded_beam_deck_cli(tmp_path):
    # examples/decks/bonded_beam.k (3 x 3, relaxed for 4 periods with *DAMPING_GLOBAL): the
    # deflection ratio to Timoshenko of the Python example at 3 x 3, within 1e-9 (the same run)
    import bonded_beam as ex

    _cli(EXAMPLES / "decks" / "bonded_beam.k", tmp_path, "--no-usd")
    res = ex.beam(3, "cpu", None)
    assert _beam_ratio(tmp_path, 3) == pytest.approx(res["mid"] / float(ex.timoshenko(
        np.array([res["span"] / 2]), res["span"], ex.RHO * ex.G * ex.H * ex.H, ex.H**4 / 12.0, ex.H * ex.H)[0]),
        rel=1e-9)


def _discharged(out: Path, stem: str, rho: float = 2500.0):
    t, m = [], []
    for time, frame in _frames(out, stem):
        r = frame.point_data["radius"] if "radius" in frame.point_data else None
        z = frame.points[:, 2]
        t.append(time)
        m.append(float(np.sum(4 / 3 * math.pi * np.asarray(r)[z > -5e-3] ** 3 * rho)))
    m = np.asarray(m)
    return np.asarray(t), m[0] - m


def test_hopper_deck_cli_small(tmp_path):
    # a shallow silo deck (10 d wide, 10 d of fill, the plug opens at 0.05 s) for 0.1 s: the
    # example's quick checks: discharged mass starts at 0, never decreases (deleted spheres do not
    # return), and something has come out (the spheres above the orifice fall 12 mm in 0.05 s)
    import hopper

    scene, options = hopper.make_scene(10, 6, 10, 0.05)
    p = write_deck(scene, tmp_path / "hopper.k", end_time=0.1, output_interval=0.01, **options)
    _cli(p, tmp_path, "--no-usd")
    t, m = _discharged(tmp_path, "hopper")
    assert len(t) == 11 and m[0] == 0.0 and np.all(np.diff(m) >= -1e-12) and m[-1] > 0.0
    _check_d3plot_against_vtk(tmp_path, "hopper")  # with deleted spheres


def _hopper_band(out: Path, stem: str, t_open: float, silo_d: float = 16.0, orifice_d: float = 6.0):
    # the example's Beverloo band (hopper.run): hopper.BAND's (C, k) with the bulk density of the
    # settled fill, measured by hopper.bulk_density on the frame at the opening
    import hopper

    frames = list(_frames(out, stem))
    _, m = min(frames, key=lambda f: abs(f[0] - t_open))  # the frame nearest the opening
    rho_b, _ = hopper.bulk_density(m.points, np.asarray(m.point_data["radius"], dtype=np.float64),
                                   0.5 * silo_d * hopper.D_MEAN)
    d = 2.0 * float(np.mean(m.point_data["radius"]))
    return {name: hopper.beverloo(rho_b, orifice_d * hopper.D_MEAN, d, c, k) for name, (c, k) in hopper.BAND.items()}


@pytest.mark.slow
def test_hopper_deck_cli_beverloo(tmp_path):
    # the deck of examples/decks/hopper.k (make_decks.hopper: the example's 16 d silo and 6 d
    # orifice, plug open at 0.45 s) with half its fill height (24 d, 1,021 spheres) and 1.5 s of
    # discharge, so that it runs in about 4 CPU minutes (the full deck: about 7): the Beverloo
    # rate does not depend on the fill height. The steady rate, fitted as the example fits it,
    # lies in the Beverloo band of the example's test (C = 0.55, k = 1.6 to C = 0.65, k = 1.3),
    # with the bulk density of this run's settled fill, measured as the example measures it
    # (the full deck gave 0.207 kg/s in 0.191-0.267; this one 0.202 in 0.188-0.262)
    import hopper
    from decks import make_decks

    p = make_decks.hopper(tmp_path, height=24.0, duration=1.5)
    _cli(p, tmp_path, "--no-usd", "--no-d3plot")
    t, m = _discharged(tmp_path, "hopper")
    sel = t >= 0.45  # the plug opens at 0.45 s (the deck's curve)
    total = float(read_deck(p).scene.sphere_arrays()["mass"].sum())
    rate, _ = hopper.steady_rate(t[sel] - 0.45, m[sel], total)
    band = _hopper_band(tmp_path, "hopper", 0.45)
    assert rate is not None and m.max() > 0
    assert band["low"] <= rate <= band["high"], (rate, band)
