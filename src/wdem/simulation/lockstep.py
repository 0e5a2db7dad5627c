"""Stepping several simulations in lockstep (:class:`wdem.BatchSimulation`).

:func:`advance` is :meth:`wdem.Simulation.step`'s loop run for many simulations at once: chunk by
chunk of ``check_interval`` steps, every simulation with steps left launches its chunk (its own
captured step graph replayed; on CUDA each on a stream of its own, forked from the device's
current stream and joined back before the status words are read), then each one reads its
status words once (an overflow adds the steps to redo, a non-finite state raises) and re-sorts
its spheres when due (``sort_every``). Each
simulation takes exactly the launches of its own ``step``, so on the CPU its result is bitwise
that of stepping it alone.
"""

from __future__ import annotations

from typing import Sequence

import warp as wp


def advance(sims: Sequence, counts: Sequence[int], streams: Sequence | None = None,
            names: Sequence[str] | None = None) -> None:
    """Advance ``sims[k]`` by ``counts[k]`` steps, all in lockstep chunks; ``streams``: one CUDA
    stream per simulation (None: one after the other on the current stream). An error of
    simulation k carries a note naming it (``names[k]``)."""
    remaining = [int(c) for c in counts]
    if any(c < 0 for c in remaining):
        raise ValueError(f"advance: step counts must be >= 0, got {list(counts)}")
    while True:
        active = [k for k, r in enumerate(remaining) if r > 0]
        if not active:
            return
        chunks = {k: min(remaining[k], sims[k].check_interval, sims[k]._steps_to_sort()) for k in active}
        if streams is not None:
            main = wp.get_stream(sims[active[0]].device)
            for k in active:
                with wp.ScopedStream(streams[k], sync_enter=True):  # fork: waits for the work so far
                    sims[k]._launch(chunks[k])
            for k in active:
                main.wait_stream(streams[k])  # join before the status reads
        else:
            for k in active:
                sims[k]._launch(chunks[k])
        for k in active:
            sim = sims[k]
            sim._steps += chunks[k]
            remaining[k] -= chunks[k]
            try:
                redo = sim._check_status()
                remaining[k] += redo
                sim._resort_if_due(redo)  # as in Simulation.step (wdem.simulation.reorder)
            except Exception as exc:
                if hasattr(exc, "add_note"):
                    exc.add_note(f"in {names[k] if names else f'simulation {k}'} of the batch")
                raise

