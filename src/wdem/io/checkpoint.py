"""Rotating checkpoints of a run and resuming from them.

``sim.run(duration, checkpoint_every=dt_c, checkpoint_dir=d)`` writes, every ``dt_c`` of
simulated time, a restartable snapshot (:mod:`wdem.io.snapshot`) of the simulation into ``d``
as ``ckpt_<step>.npz``, keeping the newest ``checkpoint_keep``. The first checkpoint also
writes ``scene.pkl``: the scene description and the build options (pickled, so callables in
the scene, e.g. a ``RigidMotion(function=...)``, must be importable functions).

Every file is written under a temporary name, flushed to disk (``fsync``) and then renamed
(``os.replace``, atomic on POSIX and Windows): a run killed at any moment, even inside a write,
leaves only complete checkpoints under their final names (and at most one ``*.tmp.npz``, which
:func:`resume` ignores and the next write replaces).

:func:`resume` (``wdem.resume``) rebuilds the simulation from ``scene.pkl`` and loads the newest
checkpoint: stepping it on continues bit for bit like the uninterrupted run on the same device.
"""

from __future__ import annotations

import logging
import os
import pickle
import re
from pathlib import Path

__all__ = ["write_checkpoint", "resume", "checkpoints"]

log = logging.getLogger("wdem.io")

_NAME = re.compile(r"^ckpt_(\d{12})\.npz$")
SCENE_FILE = "scene.pkl"


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def checkpoints(directory) -> list[Path]:
    """The complete checkpoints in ``directory``, oldest first."""
    d = Path(directory)
    if not d.is_dir():
        return []
    found = sorted((int(m.group(1)), p) for p in d.iterdir() if (m := _NAME.match(p.name)))
    return [p for _, p in found]


def write_checkpoint(sim, directory, keep: int = 2) -> Path:
    """Write a checkpoint of ``sim`` (between steps) into ``directory``; keep the newest ``keep``."""
    from .snapshot import save_snapshot

    keep = int(keep)
    if keep < 1:
        raise ValueError(f"checkpoint_keep must be >= 1, got {keep}")
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    scene_file = d / SCENE_FILE
    if not scene_file.exists():
        scene = getattr(sim, "scene", None)
        if scene is None:
            raise ValueError("write_checkpoint: this simulation does not know its scene (build it with Scene.build)")
        try:
            data = pickle.dumps({"scene": scene, "build_options": dict(sim.build_options)})
        except (pickle.PicklingError, AttributeError, TypeError) as exc:
            raise ValueError(f"write_checkpoint: the scene cannot be pickled ({exc}); checkpoints need a scene "
                             "without lambdas or local functions (use module-level functions for motions)") from exc
        _atomic_write_bytes(scene_file, data)
    final = d / f"ckpt_{sim.steps:012d}.npz"
    tmp = d / f"ckpt_{sim.steps:012d}.tmp.npz"
    save_snapshot(sim, tmp)
    with open(tmp, "rb+") as f:
        os.fsync(f.fileno())
    os.replace(tmp, final)
    for old in checkpoints(d)[:-keep]:
        old.unlink(missing_ok=True)
    log.info("wdem: checkpoint of step %d in %s", sim.steps, d)
    return final


def resume(directory, device: str | None = None):
    """The simulation of the newest checkpoint in ``directory``: the scene rebuilt with the saved
    build options (``device`` overrides the device; resuming on another device continues the
    run, but not bit for bit), its state loaded. ``FileNotFoundError`` if there is none."""
    from .snapshot import load_snapshot

    d = Path(directory)
    found = checkpoints(d)
    if not (d / SCENE_FILE).exists() or not found:
        raise FileNotFoundError(f"resume: no complete checkpoint in {str(d)!r} (sim.run(..., checkpoint_every=, "
                                "checkpoint_dir=) writes them)")
    with open(d / SCENE_FILE, "rb") as f:
        saved = pickle.load(f)
    options = dict(saved["build_options"])
    if device is not None:
        options["device"] = device
    sim = saved["scene"].build(**options)
    load_snapshot(sim, found[-1])
    log.info("wdem: resumed at step %d from %s", sim.steps, found[-1])
    return sim
