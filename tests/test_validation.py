"""Bad input gets a clear error naming the field and index."""

import math

import numpy as np
import pytest

import wdem

MAT = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"density": 0.0}, "density"),
        ({"density": -1.0}, "density"),
        ({"density": math.nan}, "density"),
        ({"youngs_modulus": math.inf}, "youngs_modulus"),
        ({"poisson_ratio": 0.5}, "poisson_ratio"),
        ({"poisson_ratio": -1.0}, "poisson_ratio"),
    ],
)
def test_material_rejects(kwargs, match):
    args = {"density": 2500.0, "youngs_modulus": 5e6, "poisson_ratio": 0.3, **kwargs}
    with pytest.raises(ValueError, match=match):
        wdem.Material(**args)


def test_bulk_modulus():
    assert MAT.bulk_modulus == pytest.approx(5e6 / (3 * (1 - 0.6)))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"ndamp": 1.2}, "ndamp"),
        ({"tdamp": -0.1}, "tdamp"),
        ({"fric": -0.1}, "fric"),
        ({"fricr": -1.0}, "fricr"),
        ({"normk": 0.0}, "normk"),
        ({"sheark": 0.0}, "sheark"),
        ({"ndamp": math.nan}, "ndamp"),
        ({"rolling": "spring"}, "rolling"),
        ({"rolling_damping": 2.0}, "rolling_damping"),
    ],
)
def test_contact_rejects(kwargs, match):
    with pytest.raises(ValueError, match=match):
        wdem.ContactModel(**kwargs)


def test_contact_unknown_keyword():
    with pytest.raises(TypeError):
        wdem.ContactModel(nadmp=0.3)


def test_contact_frics_alias():
    assert wdem.ContactModel(frics=0.3).fric == 0.3
    with pytest.raises(ValueError, match="not both"):
        wdem.ContactModel(fric=0.2, frics=0.3)


def test_fric_zero_with_rolling_warns():
    with pytest.warns(UserWarning, match="central force"):
        wdem.ContactModel(fric=0.0, fricr=0.01)


def scene(**kw):
    return wdem.Scene(gravity=(0, 0, -9.81), contact=wdem.ContactModel(fric=0.3, **kw))


@pytest.mark.parametrize(
    "positions, radii, match",
    [
        ([[0, 0, 0], [1, 0, 0]], [0.1, -0.1], r"radii\[1\]"),
        ([[0, 0, 0], [1, 0, 0]], [0.1, 0.0], r"radii\[1\]"),
        ([[0, 0, 0], [1, 0, math.nan]], [0.1, 0.1], r"positions\[1\]"),
        ([[0, 0, 0], [1, 0, math.inf]], [0.1, 0.1], r"positions\[1\]"),
        ([[0, 0, 0], [1, 0, 0]], [0.1, 0.1, 0.1], "shape"),
        ([[0, 0], [1, 0]], [0.1, 0.1], "shape"),
        (np.zeros((0, 3)), [], "empty"),
    ],
)
def test_spheres_reject(positions, radii, match):
    with pytest.raises(ValueError, match=match):
        scene().add_spheres(positions, radii, material=MAT)


def test_sphere_fields_reject():
    s = scene()
    with pytest.raises(ValueError, match="velocities"):
        s.add_spheres([[0, 0, 0]], 0.1, material=MAT, velocities=[[0, 0]])
    with pytest.raises(ValueError, match=r"velocities\[0\]"):
        s.add_spheres([[0, 0, 0]], 0.1, material=MAT, velocities=[[0, 0, math.nan]])
    with pytest.raises(ValueError, match=r"mass\[0\]"):
        s.add_spheres([[0, 0, 0]], 0.1, material=MAT, mass=[-1.0])
    with pytest.raises(ValueError, match="fixed"):
        s.add_spheres([[0, 0, 0]], 0.1, material=MAT, fixed=[1])
    with pytest.raises(ValueError, match="fixed"):
        s.add_spheres([[0, 0, 0]], 0.1, material=MAT, fixed=np.array([True]), velocities=[[1.0, 0, 0]])
    with pytest.raises(TypeError, match="Material"):
        s.add_spheres([[0, 0, 0]], 0.1, material="steel")
    with pytest.raises(ValueError, match="volume_form"):
        s.add_spheres([[0, 0, 0]], 0.1, material=MAT, volume_form=True)
    assert s.num_spheres == 0  # nothing was half-added


def test_spin_without_friction_rejected():
    s = wdem.Scene(contact=wdem.ContactModel(fric=0.0))
    with pytest.raises(ValueError, match="fric"):
        s.add_spheres([[0, 0, 0]], 0.1, material=MAT, angular_velocities=[[0, 0, 1.0]])


def test_mass_and_inertia_forms():
    """Masses and inertias: paper eq. 1 defaults, explicit MASS/INERTIA, and the VOLUME form
    scaled by the density."""
    s = scene()
    s.add_spheres([[0, 0, 0]], 0.1, material=MAT)
    s.add_spheres([[1, 0, 0]], 0.1, material=MAT, mass=[2.0], inertia=[0.01])
    # the paper's *ELEMENT_DISCRETE_SPHERE_VOLUME example values, for rho = 1
    s.add_spheres([[2, 0, 0]], 5.14, material=wdem.Material(7.83e-6, 207.0, 0.3), mass=[570.2710],
                  inertia=[6036.748], volume_form=True)
    a = s.sphere_arrays()
    m0 = 4 / 3 * math.pi * 0.1**3 * 2500
    assert a["mass"][0] == pytest.approx(m0)
    assert a["inertia"][0] == pytest.approx(0.4 * m0 * 0.01)
    assert a["mass"][1] == 2.0 and a["inertia"][1] == 0.01
    assert a["mass"][2] == pytest.approx(570.2710 * 7.83e-6)
    assert a["inertia"][2] == pytest.approx(6036.748 * 7.83e-6)
    # the paper's volume-form mass is 4/3 pi r^3 at rho = 1; its radius is printed to
    # 3 digits (5.14 +- 0.005, i.e. +-0.3% in r^3)
    assert 570.2710 == pytest.approx(4 / 3 * math.pi * 5.14**3, rel=3e-3)


def test_plane_rejects():
    with pytest.raises(ValueError, match="zero length"):
        scene().add_plane((0, 0, 0), (0, 0, 0))
    with pytest.raises(ValueError, match="normal"):
        scene().add_plane((0, 0, 0), (0, 0, math.nan))


def test_build_rejects():
    s = scene()
    with pytest.raises(ValueError, match="no spheres"):
        s.build()
    s.add_spheres([[0, 0, 0]], 0.1, material=MAT)
    with pytest.raises(ValueError, match="precision"):
        s.build(precision="float16")
    with pytest.raises(ValueError, match="dt"):
        s.build(dt=-1.0)
    with pytest.raises(ValueError, match="bsort"):
        s.build(safe=False)
    with pytest.raises(ValueError, match="skin"):
        s.build(skin=0.0)


def test_large_dt_warns():
    s = scene()
    s.add_spheres([[0, 0, 0]], 0.1, material=MAT)
    dt_crit = wdem.critical_time_step(s.sphere_arrays(), s.contact)
    with pytest.warns(UserWarning, match="critical"):
        sim = s.build(dt=2 * dt_crit)
    assert sim.dt == 2 * dt_crit
    auto = s.build()
    assert auto.dt == pytest.approx(0.2 * dt_crit)
