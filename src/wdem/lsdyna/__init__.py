"""LS-DYNA keyword decks in and out: run the cards users already have.

- :func:`read_deck` reads a deck (``.k``, ``.key``, ``.dyn``; fixed, long and free format,
  ``*INCLUDE``, ``*PARAMETER``) into a :class:`Deck`: a :class:`wdem.Scene`, the options of
  :meth:`wdem.Scene.build`, the end time and the output interval.
- :func:`run_deck` (and ``python -m wdem.lsdyna DECK --device cuda:0 --out out/``) runs it to
  ``*CONTROL_TERMINATION`` ENDTIM and writes USD, VTK and d3plot frames at the
  ``*DATABASE_BINARY_D3PLOT`` interval.
- :func:`write_deck` writes a scene as a deck that reads back to a bitwise-identical run.

Which keyword and field maps to which wdem call, and which fields wdem cannot honour, is in
``docs/coming_from_lsdyna.md`` ("Keyword decks"); the card layouts are in
:mod:`wdem.lsdyna.keywords`. Errors are :class:`DeckError` with file and line.

wdem's comment-card extension: a line ``$WDEM> text`` is a comment to LS-DYNA and the line
``text`` to wdem. wdem uses it for what LS-DYNA has no field for: ``*WDEM_OPTIONS`` (key=value
options of the keyword just before it), ``*WDEM_BUILD`` (build options) and
``*WDEM_PAIR_CONTACT`` (a law between two parts).
"""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path

from .parser import DeckError
from .reader import Deck, Skipped, read_deck
from .writer import write_deck

__all__ = ["Deck", "DeckError", "Skipped", "read_deck", "run_deck", "write_deck"]

log = logging.getLogger("wdem")


def run_deck(path: str | os.PathLike, device: str = "cpu", out: str | os.PathLike = "out", *,
             end_time: float | None = None, output_interval: float | None = None, usd: bool = True,
             vtk: bool = True, d3plot: bool = True):
    """Read the deck at ``path``, build it on ``device`` and run it to its end time, writing frames.

    Frames (the initial state, every ``output_interval`` rounded to whole steps, and the final
    state) go to ``out/<deck>.usdc``
    (:class:`wdem.io.UsdWriter`, if usd-core is installed) and ``out/<deck>_vtk/`` (a ``.pvd``
    series, :class:`wdem.io.VtkWriter`, if meshio is installed) and ``out/<deck>_d3plot/d3plot``
    (:class:`wdem.io.D3plotWriter`: centres, velocities and times, no radii; if lasso-python is
    installed, ``pip install "wdem[lsdyna]"``).

    Args:
        path: the keyword deck.
        device: Warp device, ``"cpu"`` or ``"cuda:0"``.
        out: output folder (created).
        end_time: overrides ``*CONTROL_TERMINATION`` ENDTIM [time].
        output_interval: overrides ``*DATABASE_BINARY_D3PLOT`` DT [time]; default: the deck's, or
            ``end_time / 100``.
        usd, vtk, d3plot: write those outputs.

    Returns the :class:`wdem.Simulation` at the end.
    """
    deck = read_deck(path)
    t_end = deck.end_time if end_time is None else float(end_time)
    if t_end is None or not math.isfinite(t_end) or t_end <= 0.0:
        raise DeckError("run_deck: the deck has no *CONTROL_TERMINATION ENDTIM > 0 (or pass end_time=)", path)
    interval = output_interval if output_interval is not None else deck.output_interval
    interval = t_end / 100.0 if interval is None else float(interval)
    if not math.isfinite(interval) or interval <= 0.0:
        raise DeckError(f"run_deck: the output interval must be > 0, got {interval!r}", path)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sim = deck.build(device=device)
    stem = Path(path).stem
    writers = []
    if usd:
        try:
            from ..io import UsdWriter

            writers.append(UsdWriter.from_simulation(out / f"{stem}.usdc", sim, fps=min(1.0 / interval, 240.0)))
        except ImportError:
            log.warning("run_deck: usd-core is not installed: no USD output")
    if vtk:
        try:
            from ..io import VtkWriter

            writers.append(VtkWriter.from_simulation(out / f"{stem}_vtk", sim))
        except ImportError:
            log.warning("run_deck: meshio is not installed: no VTK output")
    if d3plot:
        try:
            from ..io import D3plotWriter

            writers.append(D3plotWriter.from_simulation(out / f"{stem}_d3plot", sim))
        except ImportError:
            log.warning('run_deck: lasso-python is not installed: no d3plot output (pip install "wdem[lsdyna]")')
    every = max(1, int(round(interval / sim.dt)))

    class _All:
        @staticmethod
        def write_frame(s) -> None:
            for w in writers:
                w.write_frame(s)

    try:
        sim.run(t_end, output=_All if writers else None, output_every=every)
        if writers and sim.steps % every:
            _All.write_frame(sim)  # the final state, as LS-DYNA's last d3plot state
    finally:
        for w in writers:
            w.close()
    log.info("run_deck: %s: %d steps of %.4g to t = %.6g, frames every %d steps in %s", path, sim.steps, sim.dt,
             sim.time, every, out)
    return sim
