"""Outputs: USD point instancers, VTK particle files, restartable snapshots.

- :class:`UsdWriter` (:mod:`wdem.io.usd`): a ``.usdc`` stage with one PointInstancer,
  time-sampled, chunked into value clips for long runs; mesh walls as ``UsdGeom.Mesh``.
  Needs ``usd-core``.
- :class:`VtkWriter` (:mod:`wdem.io.vtk`): ``.vtu`` files per frame and a ``.pvd`` index for
  ParaView. Needs ``meshio``.
- :class:`D3plotWriter` (:mod:`wdem.io.d3plot`): an LS-DYNA d3plot of the sphere centres,
  velocities and times, for LS-PrePost. Needs ``lasso-python`` (``wdem[lsdyna]``).
- :func:`save_snapshot`, :func:`load_snapshot` (:mod:`wdem.io.snapshot`): ``.npz`` restart files.

Both writers take frames with :meth:`write_frame(sim) <UsdWriter.write_frame>` or from arrays
with ``write(time, positions, radii, ...)``, and are what ``Simulation.run(output=...)``
calls. The optional dependencies are imported only when a writer is created.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from .snapshot import load_snapshot, save_snapshot
from .usd import UsdWriter
from .vtk import VtkWriter

__all__ = ["D3plotWriter", "UsdWriter", "VtkWriter", "load_snapshot", "open_usd", "open_writer", "save_snapshot"]

log = logging.getLogger("wdem.io")


def __getattr__(name: str):
    # D3plotWriter is imported on first use, so that ``import wdem.io`` stays light
    if name == "D3plotWriter":
        from .d3plot import D3plotWriter

        return D3plotWriter
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


USD_SUFFIXES = (".usd", ".usdc", ".usda")


def open_writer(path: str | os.PathLike, sim, **kwargs) -> UsdWriter | VtkWriter:
    """A writer for ``sim`` chosen by the path: ``.usd``/``.usdc``/``.usda``: :class:`UsdWriter`;
    ``.pvd``: :class:`VtkWriter` in that file's folder with its stem as prefix; anything else:
    a :class:`VtkWriter` into that folder. ``kwargs`` go to the writer."""
    p = Path(path)
    if p.suffix in USD_SUFFIXES:
        return UsdWriter.from_simulation(p, sim, **kwargs)
    if p.suffix == ".pvd":
        kwargs.setdefault("prefix", p.stem)
        return VtkWriter.from_simulation(p.parent, sim, **kwargs)
    if p.suffix:
        raise ValueError(f"open_writer: unknown output type {p.suffix!r} (use .usdc, .usd, .usda, .pvd or a folder)")
    return VtkWriter.from_simulation(p, sim, **kwargs)


def open_usd(path: str | os.PathLike, sim=None, **kwargs):
    """A :class:`UsdWriter` at ``path`` (from ``sim`` when given: its prototypes and walls), or
    ``None`` with a warning when usd-core is not installed, so that an example's plots and
    numbers are still written (``pip install usd-core`` adds the stage)."""
    try:
        return UsdWriter.from_simulation(path, sim, **kwargs) if sim is not None else UsdWriter(path, **kwargs)
    except ImportError as exc:
        log.warning("wdem: no USD output (%s): pip install usd-core", exc)
        return None
