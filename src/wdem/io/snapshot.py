"""Restartable snapshots: every device array that determines the next steps, in one ``.npz``.

A snapshot holds the arrays that :meth:`wdem.Simulation.checkpoint_arrays` names (both
particle-state buffers, the status words, the neighbour lists with their contact history
and backups, wall contact history, force accumulators, external forces when switched on),
the step count and the pair-list capacity. Loading it into a simulation built from the same
scene with the same build arguments continues bit for bit like the uninterrupted run on the
same device (the step kernels are deterministic there).

Constant data (sphere properties, planes, contact parameters, dt) come from the scene and the
build and are not restored: they are stored only to check, on loading, that the target
simulation is built the same way (same sphere properties and planes, sphere count, precision,
rotational DOF, dt, skin, rebuild interval, list schedule); a mismatch raises ``ValueError``.

The file is a plain numpy ``.npz``: ``array__<name>`` entries (Warp structs as numpy structured
arrays, vectors as (N, 3)), ``check__<name>`` arrays and ``meta__<name>`` scalars, readable
without pickle. A feature that adds device state registers its arrays in
``checkpoint_arrays``; this module then saves and restores them without change.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np
import warp as wp

from ..neighbors import Status

__all__ = ["save_snapshot", "load_snapshot", "FORMAT_VERSION"]

log = logging.getLogger("wdem.io")

FORMAT_VERSION = 1


def _build_meta(sim) -> dict[str, np.ndarray]:
    """What identifies the build: must match between the saved and the loading simulation."""
    return {
        "n": np.int64(sim.n),
        "precision": np.str_(sim.precision),
        "rotational": np.bool_(sim.rotational),
        "half_list": np.bool_(sim.half_list),
        "n_planes": np.int64(sim.n_planes),
        "dt": np.float64(sim.dt),
        "skin": np.float64(sim.skin),
        "bsort": np.int64(sim.bsort),
        "safe": np.bool_(sim.safe),
        # a re-sorting simulation's device arrays are in slot order (wdem.simulation.reorder)
        "resorting": np.bool_(sim.sort_every > 0),
    }


def _check_arrays(sim) -> dict[str, np.ndarray]:
    """Constant device data that must be equal (the same scene)."""
    # (the properties in the scene's sphere order: a re-sorted run holds them in slot order)
    return {"props": sim.to_scene_order(sim.props.numpy()), "plane_p": sim.plane_p.numpy(),
            "plane_n": sim.plane_n.numpy()}


def save_snapshot(sim, path: str | os.PathLike, compressed: bool = False) -> Path:
    """Write a restartable snapshot of ``sim`` to ``path`` (``.npz`` appended if missing).

    Call it between steps (any time outside :meth:`Simulation.step`). Returns the file written.
    """
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    entries: dict[str, np.ndarray] = {
        "meta__format": np.int64(FORMAT_VERSION),
        "meta__steps": np.int64(sim.steps),
        "meta__capacity": np.int64(sim.capacity),
        "meta__backup_capacity": np.int64(getattr(sim, "backup_capacity", 0)),
        # sliced rows (wdem.neighbors): a simulation with another slice width re-lays them on loading
        "meta__row_stride": np.int64(sim.row_stride),
        "meta__wall_cand_capacity": np.int64(sim.walls.cand_capacity if sim.walls is not None else 0),
    }
    entries.update({f"meta__{k}": v for k, v in _build_meta(sim).items()})
    entries.update({f"check__{k}": v for k, v in _check_arrays(sim).items()})
    for name, arr in sim.checkpoint_arrays().items():
        entries[f"array__{name}"] = arr.numpy()
    (np.savez_compressed if compressed else np.savez)(path, **entries)
    log.info("wdem: snapshot of step %d written to %s", sim.steps, path)
    return path


def load_snapshot(sim, path: str | os.PathLike) -> None:
    """Restore a snapshot into ``sim``, a simulation built from the same scene with the same arguments.

    Re-allocates the pair lists to the saved capacity, switches external forces on if the
    snapshot has them, copies every checkpoint array, sets the step count and drops a
    captured CUDA graph. Raises ``ValueError`` if the snapshot does not belong to such a build.
    """
    path = Path(path)
    with np.load(path, allow_pickle=False) as z:
        keys = set(z.files)
        version = int(z["meta__format"]) if "meta__format" in keys else None
        if version != FORMAT_VERSION:
            raise ValueError(f"load_snapshot({str(path)!r}): unknown snapshot format {version!r}")
        wrong = []
        for k, v in _build_meta(sim).items():
            if f"meta__{k}" not in keys and k == "resorting":
                saved = np.bool_(False)  # (snapshots written before re-sorting existed)
            else:
                saved = z[f"meta__{k}"][()]
            if saved != v:
                wrong.append(f"{k} {saved!r} (snapshot) != {v!r}")
        for k, v in _check_arrays(sim).items():
            saved = z[f"check__{k}"]
            if saved.dtype != v.dtype or saved.shape != v.shape or saved.tobytes() != v.tobytes():
                wrong.append(f"{k} differ")
        if wrong:
            raise ValueError(f"load_snapshot({str(path)!r}): the simulation is not built like the saved one: "
                             + "; ".join(wrong))
        steps = int(z["meta__steps"])
        capacity = int(z["meta__capacity"])
        saved_names = {k[len("array__"):] for k in keys if k.startswith("array__")}
        backup = int(z["meta__backup_capacity"]) if "meta__backup_capacity" in keys else 0
        saved_stride = int(z["meta__row_stride"]) if "meta__row_stride" in keys else 1  # (older snapshots: 1)
        sim.resize_lists(capacity, backup)
        wall_cand = int(z["meta__wall_cand_capacity"]) if "meta__wall_cand_capacity" in keys else 0
        if wall_cand and sim.walls is not None and wall_cand != sim.walls.cand_capacity:
            sim.walls.allocate_candidates(wall_cand)
        if "f_ext" in saved_names:
            sim.external_forces  # switches the feature on (allocates and recompiles)
        if "margin" in saved_names and not sim.fast_lists:
            # saved with fast lists (its own fast_skin, or switched on while it ran): on here too
            sim.enable_fast_lists()
        arrays = sim.checkpoint_arrays()
        if "margin" in arrays and "margin" not in saved_names:
            # saved with one skin: every margin 0, the plain half skin, until the next build
            arrays.pop("margin")
            sim.context.margins.zero_()
        # snapshots written before moving walls cached their candidates lack their build poses:
        # the lists are rebuilt at the next step instead
        stale_walls = "wall_built_poses" in arrays and "wall_built_poses" not in saved_names
        if stale_walls:
            arrays.pop("wall_built_poses")
        missing, extra = sorted(set(arrays) - saved_names), sorted(saved_names - set(arrays))
        if "cell_start" in missing and "cell_bins" in saved_names:
            raise ValueError(f"load_snapshot({str(path)!r}): the snapshot of a scene with sources was written by an "
                             "earlier wdem, whose cell grid had buckets of fixed capacity; this version's bins are "
                             "compact (wdem.neighbors), and it cannot restore the old ones: restart the run from its scene")
        if missing or extra:
            raise ValueError(f"load_snapshot({str(path)!r}): arrays differ: the simulation has {missing} in addition, "
                             f"the snapshot {extra} (features switched on in only one of them)")
        legacy = {}
        for name, dst in arrays.items():
            data = z[f"array__{name}"]
            if name in ("hist", "old_hist") and bool(data.dtype.names) != bool(dst.dtype is not sim.types.V):
                # the history folded into one vector on one side only (a CUDA snapshot on the CPU, or
                # one written before CUDA rows folded it): converted below
                legacy[name] = data
                continue
            src = wp.array(data, dtype=dst.dtype, device=dst.device)
            if src.shape != dst.shape:
                raise ValueError(f"load_snapshot({str(path)!r}): array {name!r} has shape {src.shape}, "
                                 f"the simulation's {dst.shape}")
            wp.copy(dst, src)
        if stale_walls:
            wp.copy(sim.walls.built_poses, sim.walls.poses)
            st = sim.status.numpy()
            st[Status.REBUILD] = 1
            sim.status.assign(st)
    sim.restore_steps(steps)
    if legacy:
        _convert_history(sim, legacy, saved_stride)
    sim.adopt_rows(saved_stride)
    log.info("wdem: snapshot %s loaded (step %d)", path, steps)


def _convert_history(sim, saved: dict, stride: int = 1) -> None:
    """Histories saved in the other form (:func:`wdem.interactions.mechanics.storage_type`): the
    law's struct (``xi``, ``wn``) folded into ``xi + FOLD_STEPS dt wn n``, or the reverse, with the
    normal the next step reads them with: a plane's, or the pair's centres one step back."""
    from ..interactions.mechanics import fold_host, unfold_host
    from ..simulation.lists import row_entries

    st = sim.state.numpy()
    dt = sim.dt
    back = (st["x"].astype(np.float64) - dt * st["v"].astype(np.float64))
    planes = sim.plane_n.numpy().astype(np.float64) if sim.n_planes else np.zeros((0, 3))
    rows = {"hist": ("off", "cnt", "nbr"), "old_hist": ("old_off", "old_cnt", "old_nbr")}
    n = sim.n
    for name, data in saved.items():
        dst = getattr(sim, name)
        off_a, cnt_a, nbr_a = (getattr(sim, a).numpy() for a in rows[name])
        owner, pos = row_entries(off_a[:n], cnt_a[:n], stride if name == "hist" else 1)  # (the backup: compact)
        j = nbr_a[pos]
        normal = np.zeros((len(pos), 3))
        wall = j >= n
        normal[wall] = planes[j[wall] - n]
        d = back[owner[~wall]] - back[j[~wall]]
        ln = np.linalg.norm(d, axis=1, keepdims=True)
        normal[~wall] = np.divide(d, ln, out=np.zeros_like(d), where=ln > 0)
        if data.dtype.names:  # struct -> folded vector
            out = np.zeros((len(data), 3), dtype=data["xi"].dtype)
            out[pos] = fold_host(data["xi"][pos], data["wn"][pos], normal, dt)
        else:  # folded vector -> struct
            out = np.zeros(len(data), dtype=dst.dtype.numpy_dtype())
            out["xi"][pos], out["wn"][pos] = unfold_host(data[pos].astype(np.float64), normal, dt)
        wp.copy(dst, wp.array(out, dtype=dst.dtype, device=dst.device))
