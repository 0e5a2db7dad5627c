"""wdem.spatial_order: Z-order (Morton) permutation of spheres for memory locality.

References: the Morton code as the bit interleave x0 y0 z0 x1 y1 z1 ... (computed bit by bit
here); the Z-order property that aligned 2x2x2 blocks of cells are consecutive; and the
physics does not depend on the order of the spheres (float64, rounding only)."""

import numpy as np
import pytest

import wdem
from wdem.ordering import morton_codes

MAT = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)


def naive_code(c):
    code = 0
    for b in range(21):
        for ax in range(3):
            code |= ((int(c[ax]) >> b) & 1) << (3 * b + ax)
    return code


def test_codes_interleave_the_cell_bits():
    rng = np.random.default_rng(0)
    cells = rng.integers(0, 2**21, (200, 3))
    cells[0] = (2**21 - 1, 0, 2**21 - 1)
    cells[1] = 0
    x = cells.astype(np.float64) + 0.5  # inside cell (i, j, k) of side 1, origin at the minimum
    x[1] = 0.0  # the minimum corner: cell (0, 0, 0) at the origin
    codes = morton_codes(x, cell=1.0)
    assert codes.dtype == np.uint64
    assert [int(c) for c in codes] == [naive_code(c) for c in cells]


def test_lattice_blocks_are_consecutive():
    g = np.arange(8.0)
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    order = wdem.spatial_order(x, cell=1.0)
    assert sorted(order.tolist()) == list(range(len(x)))  # a permutation
    blocks = np.floor(x[order] / 2.0).reshape(-1, 8, 3)
    assert np.all(blocks == blocks[:, :1, :])  # every 8 consecutive spheres fill one 2x2x2 block


def test_input_errors():
    with pytest.raises(ValueError, match="shape"):
        wdem.spatial_order(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="finite"):
        wdem.spatial_order(np.array([[0.0, 0.0, np.nan]]))
    with pytest.raises(ValueError, match="cell must be > 0"):
        wdem.spatial_order(np.zeros((3, 3)), cell=0.0)
    with pytest.raises(ValueError, match="too small"):
        wdem.spatial_order(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]), cell=1e-9)
    assert wdem.spatial_order(np.zeros((0, 3))).shape == (0,)


def test_order_does_not_change_the_physics():
    # a shaken frictional box, listed as given and in Z-order: float64 states agree to rounding
    # (contacts are summed in another order) after 200 steps, as the half and full lists do
    rng = np.random.default_rng(1)
    pitch = 0.0105
    g = (np.arange(6) + 0.5) * pitch
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    r = rng.uniform(0.003, 0.005, len(x))
    v = rng.normal(0, 0.5, x.shape)
    order = rng.permutation(len(x))  # a scrambled listing, then its Z-order
    x, r, v = x[order], r[order], v[order]
    z = wdem.spatial_order(x, cell=2 * r.max())

    def run(idx):
        contact = wdem.ContactModel(ndamp=0.2, tdamp=0.2, fric=0.4, fricr=0.01, normk=0.1)
        scene = wdem.Scene(contact=contact)
        scene.add_spheres(x[idx], r[idx], material=MAT, velocities=v[idx])
        side = 6 * pitch
        for ax in range(3):
            for pt, sign in ((0.0, 1.0), (side, -1.0)):
                p, n = np.zeros(3), np.zeros(3)
                p[ax], n[ax] = pt, sign
                scene.add_plane(p, n)
        sim = scene.build(precision="float64")
        sim.step(200)
        return sim

    a = run(np.arange(len(x)))
    b = run(z)
    inv = np.argsort(z)
    np.testing.assert_allclose(b.positions()[inv], a.positions(), atol=1e-9)
    np.testing.assert_allclose(b.angular_velocities()[inv], a.angular_velocities(), atol=1e-5)
    assert np.abs(a.positions() - x).max() > 1e-3  # the spheres moved and collided
