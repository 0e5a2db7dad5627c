"""Sliced pair rows (:mod:`wdem.neighbors`, "Sliced rows"): the rows of ``Simulation.ROW_SLICE``
consecutive spheres share slots, entry e of sphere i at ``off[i] + e S``. Where a row lies does not
change the physics: every row keeps its order and its sphere sums its entries in that order. So the
reference is the same simulation with each row in consecutive slots (S = 1), on the CPU with full lists
(the kernels CUDA compiles): states, histories and every row's entries must be bitwise equal
(``np.array_equal``, no tolerance) over runs with list builds, for contact laws with and without history
and wet contacts; the outputs that read the rows (``contacts()``, ``plane_history()``, ``max_overlap()``,
the health checks) must agree exactly, and a snapshot must load across slice widths."""

from __future__ import annotations

import numpy as np
import pytest

import warp as wp

import wdem
from wdem.neighbors import Status
from helpers import add_closed_box
from test_history_marks import LAWS, MAT  # the same four laws (with and without history, wet)



def shaken_box(contact, stride, monkeypatch, n_side=8):
    monkeypatch.setattr(wdem.Simulation, "ROW_SLICE", stride)
    rng = np.random.default_rng(0)
    pitch = 0.0102
    g = (np.arange(n_side) + 0.5) * pitch
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    scene = wdem.Scene(contact=contact)
    scene.add_spheres(x, rng.uniform(0.0035, 0.0052, len(x)), material=MAT, velocities=rng.normal(0, 0.3, x.shape))
    add_closed_box(scene, n_side * pitch)
    return scene.build(half_list=False, checks="off")


def rows(sim):
    """Every row's entries and histories, in row order, with their owners."""
    owner, pos = sim._row_entries()
    return owner, sim.nbr.numpy()[pos], sim.hist.numpy()[pos], sim.share.numpy()[pos]


@pytest.mark.parametrize("law", list(LAWS))
def test_sliced_rows_are_bitwise_the_consecutive_rows(law, monkeypatch):
    ref = shaken_box(LAWS[law], 1, monkeypatch)
    run = shaken_box(LAWS[law], 8, monkeypatch)
    assert ref.row_stride == 1 and run.row_stride == 8
    for _ in range(6):
        ref.step(50)
        run.step(50)
        for a, b in zip(rows(ref), rows(run)):
            assert np.array_equal(a, b)
        assert np.array_equal(ref.state.numpy(), run.state.numpy())
    assert ref.stats().list_builds == run.stats().list_builds > 2  # the builds were exercised
    if law == "linear":
        # and an overflow (this box's cell buckets fill once): the last valid rows restored from the
        # compact history backup into slices, on the device
        assert run.stats().steps_redone > 0
    assert ref.max_overlap() == run.max_overlap()
    cr, cs = ref.contacts(), run.contacts()
    assert len(cr) > 0
    for k in ("i", "j", "point", "overlap", "force_n", "force_t", "sliding", "wet"):
        assert np.array_equal(getattr(cr, k), getattr(cs, k)), k
    if LAWS[law].fric > 0:
        assert np.array_equal(ref.plane_history(), run.plane_history())


@pytest.mark.parametrize("window", [1, 32, 16])
def test_slices_pad_the_rows(window, monkeypatch):
    """A slice takes S times its longest row: the slots in use are those of sliced_offsets. Without
    windows (SLICE_WINDOW = 1) a slice is S consecutive spheres; with windows (32, the default, or 16)
    the spheres of each window are taken by decreasing row count (ties by index), which pads less."""
    from wdem.simulation.lists import slice_order, sliced_offsets

    monkeypatch.setattr(wdem.Simulation, "SLICE_WINDOW", window)
    sim = shaken_box(LAWS["linear"], 8, monkeypatch)
    assert sim.slice_window == (window if window > 1 else 0)
    sim.step(20)
    cnt = sim.cnt.numpy()
    off, need = sliced_offsets(cnt, 8, sim.slice_window)
    assert sim.pair_list_size() == need > int(cnt.sum())
    order = slice_order(cnt, 8, sim.slice_window)
    assert np.array_equal(np.sort(order), np.arange(sim.n))  # a permutation
    if window > 1:
        # the device's order is the host's (the build's own lies in the sharing bytes' memory, rewritten
        # since: ordered again here, into an array of the test's)
        assert sim._order_own == (sim.share.capacity < 4 * sim.n)
        dev_order = wp.zeros(sim.n, dtype=wp.int32, device=sim.device)
        wp.launch(sim._nk.order_slices, sim.n, [sim.cnt, wp.zeros(Status.SIZE, dtype=wp.int32), dev_order])
        assert np.array_equal(dev_order.numpy(), order)
        for b in range(0, sim.n, window):
            c = cnt[order[b:b + window]]
            assert np.all(c[:-1] >= c[1:])  # by decreasing count within the window
        assert need < sliced_offsets(cnt, 8)[1]  # less padding than slices of consecutive spheres
    else:
        assert np.array_equal(order, np.arange(sim.n))
    # every slice's spheres start at consecutive slots (the slice's base is placed by an atomic counter)
    got = sim.off.numpy()
    for s in range(-(-sim.n // 8)):
        i = order[8 * s:8 * s + 8]
        assert np.array_equal(got[i], got[i[0]] + np.arange(len(i)))
    with pytest.raises(ValueError, match="adopt_rows"):
        sim.adopt_rows(0)  # a stride is a positive slice width


@pytest.mark.parametrize("saved, loaded", [(8, 1), (1, 8), (8, 8)])
def test_snapshot_loads_across_slice_widths(saved, loaded, tmp_path, monkeypatch):
    """A snapshot of rows sliced one way, loaded into a simulation sliced another (a CUDA run's snapshot
    on the CPU): the next steps are bitwise those of the saved simulation."""
    a = shaken_box(LAWS["linear"], saved, monkeypatch)
    a.step(120)
    path = wdem.io.save_snapshot(a, tmp_path / "snap")
    b = shaken_box(LAWS["linear"], loaded, monkeypatch)
    wdem.io.load_snapshot(b, path)
    assert b.row_stride == loaded
    a.step(150)
    b.step(150)
    assert np.array_equal(a.state.numpy(), b.state.numpy())


def test_slice_window_is_checked(monkeypatch):
    monkeypatch.setattr(wdem.Simulation, "SLICE_WINDOW", 12)  # not a multiple of the slice width
    with pytest.raises(ValueError, match="SLICE_WINDOW"):
        shaken_box(LAWS["linear"], 8, monkeypatch)
    monkeypatch.setattr(wdem.Simulation, "SLICE_WINDOW", 0)
    with pytest.raises(ValueError, match="SLICE_WINDOW"):
        shaken_box(LAWS["linear"], 8, monkeypatch)
    monkeypatch.setattr(wdem.Simulation, "SLICE_WINDOW", 64)  # wider than a CUDA warp
    with pytest.raises(ValueError, match="SLICE_WINDOW"):
        shaken_box(LAWS["linear"], 8, monkeypatch)
    monkeypatch.setattr(wdem.Simulation, "SLICE_WINDOW", None)
    assert shaken_box(LAWS["linear"], 3, monkeypatch).slice_window == 0  # (the default: slices of 3 do not tile 32)


def test_row_slice_is_checked(monkeypatch):
    monkeypatch.setattr(wdem.Simulation, "ROW_SLICE", 4)
    scene = wdem.Scene(contact=LAWS["linear"])
    scene.add_spheres(np.array([[0.0, 0.0, 0.01], [0.0, 0.0, 0.03]]), 0.01, material=MAT)
    with pytest.raises(ValueError, match="ROW_SLICE"):
        scene.build(half_list=True)
    monkeypatch.setattr(wdem.Simulation, "ROW_SLICE", 0)
    with pytest.raises(ValueError, match="ROW_SLICE"):
        scene.build(half_list=False)
