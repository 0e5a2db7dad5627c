"""The CUDA step clears the contact history of an entry out of contact only while the entry's
``LIVE_MARK`` (the share byte's top bit, :mod:`wdem.neighbors`) says it may be non-zero; the CPU
clears it every step. Skipping a write of zeros over zeros changes nothing, so the reference is
the CPU's own step: with the marks switched on there (the same kernels CUDA compiles), every
state and history must be bitwise equal (``np.array_equal``, no tolerance) over runs with list
rebuilds, and every sphere entry with a non-zero history must carry the mark (the invariant the
skip relies on; plane entries are written every step)."""

from __future__ import annotations

import numpy as np
import pytest

import wdem
from helpers import add_closed_box
from wdem.neighbors import LIVE_MARK

MAT = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)
LAWS = {
    "linear": wdem.ContactModel(ndamp=0.3, tdamp=0.2, fric=0.4, fricr=0.01, normk=0.1),
    "hertz": wdem.HertzMindlin(restitution=0.5, fric=0.4, fricr=0.01),
    "wet": wdem.ContactModel(ndamp=0.3, tdamp=0.2, fric=0.4, normk=0.1, cap=1, gamma=0.07, capvol=0.02),
    "central": wdem.ContactModel(ndamp=0.3, normk=0.1),
}


def shaken_box(contact, marks, half_list):
    rng = np.random.default_rng(0)
    pitch = 0.0102
    g = (np.arange(8) + 0.5) * pitch
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    scene = wdem.Scene(contact=contact)
    scene.add_spheres(x, rng.uniform(0.0035, 0.0052, len(x)), material=MAT, velocities=rng.normal(0, 0.3, x.shape))
    add_closed_box(scene, 8 * pitch)
    sim = scene.build(half_list=half_list, checks="off")
    if marks:
        sim._live_marks = True
        sim._compile()
    return sim


def live_entries(sim):
    """Per sphere entry (plane entries are written every step and need no mark): non-zero history,
    marked."""
    owner, pos = sim._row_entries()
    pos = pos[sim.nbr.numpy()[pos] < sim.n]
    h = sim.hist.numpy()[pos].view(np.uint8).reshape(len(pos), -1)
    return h.any(axis=1), (sim.share.numpy()[pos] & LIVE_MARK) != 0


@pytest.mark.parametrize("half_list", [False, True])
@pytest.mark.parametrize("law", list(LAWS))
def test_marked_clearing_is_bitwise_the_plain_clearing(law, half_list):
    ref = shaken_box(LAWS[law], False, half_list)
    run = shaken_box(LAWS[law], True, half_list)
    for _ in range(8):
        ref.step(50)
        run.step(50)
        nonzero, marked = live_entries(run)
        assert np.all(marked[nonzero])  # a non-zero history is always marked
    assert run.stats().list_builds > 3
    assert nonzero.sum() > 0
    if law != "wet":  # (with bridges every entry is evaluated, and so marked: no skipped clearing)
        assert (~marked).sum() > 0  # unmarked apart entries, whose clearing was skipped
    for a, b in ((ref.positions(), run.positions()), (ref.velocities(), run.velocities())):
        assert np.array_equal(a, b)
    for a, b in zip(live_entries(ref)[:1], live_entries(run)[:1]):
        assert np.array_equal(a, b)
    pos_r, pos_n = ref._row_entries()[1], run._row_entries()[1]
    assert np.array_equal(ref.hist.numpy()[pos_r].view(np.uint8), run.hist.numpy()[pos_n].view(np.uint8))
