"""LS-DYNA d3plot output of the sphere centres, written with lasso-python.

:class:`D3plotWriter` collects frames and, on :meth:`~D3plotWriter.close`, writes them as a d3plot
(the geometry in ``<prefix>``, the states in ``<prefix>01``; open ``<prefix>``) with
:meth:`lasso.dyna.D3plot.write_d3plot` (lasso-python, the optional dependency
``wdem[lsdyna]``, imported when a writer is created). The d3plot holds, per state, the time
(``global_timesteps``), the node coordinates (lasso's ``node_displacement``: the d3plot's
current coordinates) and the node velocities; the geometry holds the first coordinates of
each node and the node ids (a sphere's id + 1, LS-DYNA ids start at 1). A sphere that is
deleted (or not yet created) in a state keeps its last (or first) coordinates there, with
velocity 0; :attr:`D3plotWriter.alive` tells which nodes exist in which state.

What the d3plot does not hold, and why (lasso-python 2.0, see its ``D3plot`` documentation
and ``docs/coming_from_lsdyna.md``): the sphere radius and mass. lasso's ``ArrayType`` has no
discrete-sphere element (``*ELEMENT_DISCRETE_SPHERE``) arrays, and its SPH particle arrays
(``sph_radius``, ``sph_mass``), the d3plot's only per-particle radius and mass, cannot be
written: ``write_d3plot`` raises ``numpy.exceptions.AxisError`` (axis 1 out of bounds) in
``_write_geom_sph_node_and_materials`` for the 1-D ``sph_node_indexes`` its own check demands,
and past that ``KeyError: 'numsph'`` in ``_write_states_sph``. Write the radii with
:class:`wdem.io.VtkWriter` or :class:`wdem.io.UsdWriter` alongside.

The frames are kept in memory (float32, 24 bytes per sphere and frame) until :meth:`close`.
"""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path

import numpy as np

__all__ = ["D3plotWriter"]

log = logging.getLogger("wdem.io")


def _lasso():
    try:
        from lasso.dyna import ArrayType, D3plot
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError('wdem.io.D3plotWriter needs lasso-python: pip install "wdem[lsdyna]" '
                          "(or pip install lasso-python)") from exc
    return D3plot, ArrayType


class D3plotWriter:
    """Write particle frames as the LS-DYNA d3plot ``<directory>/<prefix>`` (states in ``<prefix>01``).

    Args:
        directory: output folder (created).
        prefix: the d3plot's file name (LS-PrePost and lasso open it by this name).

    Use as a context manager, or call :meth:`close` (which writes the file). Frames must come
    in increasing simulated time; a frame with the time of the last one replaces it. What the
    file holds is in the module notes (centres, velocities and time; not the radii).
    """

    def __init__(self, directory: str | os.PathLike, prefix: str = "d3plot") -> None:
        self._D3plot, self._A = _lasso()
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        if not prefix or os.sep in prefix:
            raise ValueError(f"D3plotWriter: prefix must be a plain file name, got {prefix!r}")
        self.prefix = prefix
        self._times: list[float] = []
        self._states: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._closed = False
        self.alive: np.ndarray | None = None
        """After :meth:`close`: (states, nodes) bool, node k exists in state s."""
        self.node_ids: np.ndarray | None = None
        """After :meth:`close`: the d3plot's node ids (sphere id + 1), in node order."""

    @classmethod
    def from_simulation(cls, directory: str | os.PathLike, sim, **kwargs) -> "D3plotWriter":
        """A writer for ``sim`` (the same as ``D3plotWriter(directory, **kwargs)``)."""
        return cls(directory, **kwargs)

    def __enter__(self) -> "D3plotWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def path(self) -> Path:
        """The d3plot file (written by :meth:`close`)."""
        return self.directory / self.prefix

    @property
    def frames(self) -> int:
        """Frames (d3plot states) so far."""
        return len(self._times)

    def write_frame(self, sim) -> None:
        """Add the current state of a :class:`wdem.Simulation` as the state at ``sim.time``."""
        from .usd import simulation_ids

        self.write(sim.time, sim.positions(), ids=simulation_ids(sim), velocities=sim.velocities())

    def write(self, time: float, positions, *, ids=None, velocities=None) -> None:
        """Add one state of N spheres (N may differ from state to state).

        Args:
            time: simulated time [time].
            positions: (N, 3) centres [length].
            ids: (N,) int persistent sphere ids (>= 0); default ``0 .. N-1``. A node per id.
            velocities: (N, 3) [length/time]; default 0.
        """
        if self._closed:
            raise RuntimeError(f"D3plotWriter({str(self.path)!r}) is closed")
        t = float(time)
        if not math.isfinite(t):
            raise ValueError(f"D3plotWriter: time must be finite, got {time!r}")
        pos = np.ascontiguousarray(positions, dtype=np.float32)
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise ValueError(f"D3plotWriter.write positions: expected shape (N, 3), got {pos.shape}")
        n = pos.shape[0]
        idx = np.arange(n, dtype=np.int64) if ids is None else np.asarray(ids, dtype=np.int64).reshape(-1)
        if idx.shape != (n,) or (n and idx.min() < 0) or np.unique(idx).size != n:
            raise ValueError(f"D3plotWriter.write ids: expected {n} distinct ids >= 0, got shape {idx.shape}")
        vel = np.zeros_like(pos) if velocities is None else np.ascontiguousarray(velocities, dtype=np.float32)
        if vel.shape != (n, 3):
            raise ValueError(f"D3plotWriter.write velocities: expected shape ({n}, 3), got {vel.shape}")
        state = (idx.copy(), pos.copy(), vel.copy())
        if self._times and t == self._times[-1]:
            self._states[-1] = state
            return
        if self._times and t < self._times[-1]:
            raise ValueError(f"D3plotWriter: frames must come in increasing time: {t!r} after {self._times[-1]!r}")
        self._times.append(t)
        self._states.append(state)

    def close(self) -> None:
        """Write the d3plot (if any frame was added). Idempotent."""
        if self._closed:
            return
        self._closed = True
        if not self._states:
            log.warning("wdem: D3plotWriter(%s): no frames, no file written", self.path)
            return
        all_ids = np.unique(np.concatenate([s[0] for s in self._states]))
        m, k = all_ids.size, len(self._states)
        coords = np.zeros((k, m, 3), dtype=np.float32)
        vel = np.zeros((k, m, 3), dtype=np.float32)
        alive = np.zeros((k, m), dtype=bool)
        for s, (idx, pos, v) in enumerate(self._states):
            j = np.searchsorted(all_ids, idx)
            coords[s, j], vel[s, j], alive[s, j] = pos, v, True
        # a node absent from a state keeps its last coordinates (before its first state: its first)
        for s in range(1, k):
            gone = ~alive[s]
            coords[s, gone] = coords[s - 1, gone]
        for s in range(k - 2, -1, -1):
            unborn = ~alive[s] & ~alive[: s + 1].any(axis=0)
            coords[s, unborn] = coords[s + 1, unborn]
        A = self._A
        d = self._D3plot()
        d.arrays[A.node_ids] = (all_ids + 1).astype(np.int32)
        d.arrays[A.node_coordinates] = coords[0].copy()
        d.arrays[A.node_displacement] = coords
        d.arrays[A.node_velocity] = vel
        d.arrays[A.global_timesteps] = np.asarray(self._times, dtype=np.float32)
        d.write_d3plot(str(self.path))
        self.alive, self.node_ids = alive, all_ids + 1
        self._states.clear()
        log.info("wdem: wrote %d d3plot states of %d nodes to %s", k, m, self.path)
