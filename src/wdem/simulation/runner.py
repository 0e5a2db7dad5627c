"""Running a :class:`wdem.Simulation`: ``run`` with callbacks, progress and output frames, and the
gentle resolution of initial overlaps (:mod:`wdem.relax`).
"""

from __future__ import annotations

import logging
import math

import numpy as np
import warp as wp

from ..neighbors import Status
from ..relax import make_relax_kernels

log = logging.getLogger("wdem")


class RunnerMixin:
    """Runs with callbacks, progress bars and outputs; overlap relaxation."""

    def run(self, duration: float, progress: bool = False, callbacks: list | tuple = (), every: int | None = None,
            output: object = None, output_every: int | None = None, checkpoint_every: float | None = None,
            checkpoint_dir=None, checkpoint_keep: int = 2) -> None:
        """Advance by ``duration`` [time] (rounded to whole steps), with an optional progress bar,
        callbacks and output frames.

        Args:
            duration: simulated time to advance [time], rounded to whole steps.
            progress: show a tqdm progress bar (in steps).
            callbacks: functions ``fn(sim)``, each called every ``every`` steps, or pairs
                ``(k, fn)``, called every ``k`` steps. A callback returning ``True`` ends the run
                at that step (the remaining steps are not taken).
            every: interval in steps of the callbacks given without one, and of the output when
                ``output_every`` is None.
            output: an object with ``write_frame(sim)`` (:class:`wdem.io.UsdWriter`,
                :class:`wdem.io.VtkWriter`, ...; the caller closes it), or a path whose suffix
                picks the writer (``.usdc``/``.usd``/``.usda``: USD; ``.pvd`` or a folder: VTK),
                opened and closed by this call (:func:`wdem.io.open_writer`).
            output_every: steps between output frames (default ``every``).
            checkpoint_every: simulated time between checkpoints [time] (rounded to whole steps),
                written into ``checkpoint_dir`` atomically, the newest ``checkpoint_keep`` kept;
                :func:`wdem.resume` continues from the newest (:mod:`wdem.io.checkpoint`).

        Intervals count absolute steps: an interval ``k`` fires whenever ``sim.steps`` reaches a
        multiple of ``k``, and at the start if the run begins at step 0, so the initial state is
        recorded once and consecutive runs neither repeat nor skip a frame; an output opened
        from a path also gets the state at the start. At one step the callbacks run in order,
        then the output.
        """
        duration = float(duration)
        if not math.isfinite(duration) or duration < 0.0:
            raise ValueError(f"run: duration must be finite and >= 0, got {duration!r}")
        total = int(round(duration / self.dt))

        def interval(k, what: str) -> int:
            if k is None:
                raise ValueError(f"run: {what} needs an interval in steps: pass every= (or output_every=)")
            if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
                raise ValueError(f"run: the interval of {what} must be an integer >= 1, got {k!r}")
            return int(k)

        events = []  # (interval, fn(sim)); the output last
        for cb in callbacks:
            if callable(cb):
                k, fn = every, cb
            elif isinstance(cb, (tuple, list)) and len(cb) == 2 and callable(cb[1]):
                k, fn = cb
            else:
                raise TypeError(f"run: a callback must be fn(sim) or a pair (k, fn(sim)), got {cb!r}")
            events.append((interval(k, f"callback {getattr(fn, '__name__', fn)!r}"), fn))
        writer, owned = None, False
        if output is not None:
            k_out = interval(output_every if output_every is not None else every, "the output")
            if callable(getattr(output, "write_frame", None)):
                writer = output
            elif isinstance(output, str) or hasattr(output, "__fspath__"):
                from ..io import open_writer

                writer, owned = open_writer(output, self), True
            else:
                raise TypeError(f"run: output must have a write_frame(sim) method or be a path, got {output!r}")

            def write(sim) -> None:  # never ends the run, whatever write_frame returns
                writer.write_frame(sim)

            events.append((k_out, write))

        if checkpoint_every is not None or checkpoint_dir is not None:
            if checkpoint_every is None or checkpoint_dir is None:
                raise ValueError("run: checkpoints need both checkpoint_every= [time] and checkpoint_dir=")
            ce = float(checkpoint_every)
            if not math.isfinite(ce) or ce <= 0.0:
                raise ValueError(f"run: checkpoint_every must be a time > 0, got {checkpoint_every!r}")
            from ..io.checkpoint import write_checkpoint

            k_ck = max(1, int(round(ce / self.dt)))

            def checkpoint(sim) -> None:
                if sim.steps > 0:
                    write_checkpoint(sim, checkpoint_dir, checkpoint_keep)

            events.append((k_ck, checkpoint))

        def fire() -> bool:
            s, stop = self._steps, False
            for k, fn in events:
                if s % k == 0 and fn(self) is True:
                    stop = True
            return stop

        bar = None
        try:
            if progress:
                from tqdm.auto import tqdm

                bar = tqdm(total=total, unit="step", desc="wdem")
            bar_chunk = max(1, min(self.check_interval, total // 100 or 1)) if progress else total
            end = self._steps + total
            stop = False
            if self._steps == 0:
                stop = fire()
            elif owned:
                writer.write_frame(self)  # a new file starts with the state at the start of the run
            while self._steps < end and not stop:
                s = self._steps
                nxt = min([end, s + bar_chunk] + [(s // k + 1) * k for k, _ in events])
                self.step(nxt - s)
                if bar is not None:
                    bar.update(nxt - s)
                stop = fire()
            if self.health is not None and self.health.due_at_run_end():
                self.health.check()  # the state at the end of the run is surveyed (wdem.health)
        finally:
            if bar is not None:
                bar.close()
            if owned:
                writer.close()

    def max_overlap(self) -> float:
        """Deepest current overlap, sphere-sphere or sphere-plane, as a fraction of the smaller radius."""
        _, kernel = make_relax_kernels(self.types, self.n_planes)
        out = wp.zeros(self.n, dtype=self.types.F, device=self.device)
        wp.launch(kernel, self.n, [self.state, self.props, self.off, self.cnt, self.nbr, self.plane_p, self.plane_n,
                                   out, self.row_stride], device=self.device)
        return float(out.numpy().max())

    def resolve_overlaps(self, tolerance: float = 0.01, max_speed: float | None = None, max_steps: int = 200000,
                         check_every: int = 50) -> int:
        """Push overlapping spheres apart gently before a run (see :mod:`wdem.relax`).

        Args:
            tolerance: stop when the deepest overlap is below this fraction of the smaller radius.
            max_speed: speed cap during relaxation [length/time]; default ``0.01 r_min / dt``
                (a sphere moves at most 1% of the smallest radius per step).
            max_steps: give up (RuntimeError) after this many steps.
            check_every: steps between overlap checks.

        Returns the number of relaxation steps. Afterwards velocities and spins are zero,
        contact history is cleared and the clock is back at t = 0.
        """
        if self._steps != 0:
            raise RuntimeError("resolve_overlaps: call it before the first step")
        if not tolerance > 0.0:
            raise ValueError(f"resolve_overlaps: tolerance must be > 0, got {tolerance!r}")
        rest, _ = make_relax_kernels(self.types, self.n_planes)
        F, V = self.types.F, self.types.V
        v_max = float(max_speed) if max_speed is not None else 0.01 * float(self._radius.min()) / self.dt
        gravity, self._gravity = self._gravity, V(0.0, 0.0, 0.0)
        self._graph = None
        use_graph, self.use_graph = self.use_graph, False
        self._v_cap = F(v_max)
        self._compile(speed_cap=True)
        done = 0
        try:
            while self.max_overlap() > tolerance:
                if done >= max_steps:
                    raise RuntimeError(
                        f"resolve_overlaps: deepest overlap still {self.max_overlap():.3g} radii after {done} steps; "
                        "raise max_steps or max_speed, or start from a less overlapping configuration"
                    )
                self.step(check_every)
                done += check_every
        finally:
            self._gravity = gravity
            self.use_graph = use_graph
            self._v_cap = F(0.0)
            self._compile()
        # back to rest at t = 0, with the state in buffer 0
        wp.launch(rest, self.n, [self.state], device=self.device)
        if self._steps % 2:
            wp.copy(self._bufs[0], self._bufs[1])
        if self._history:
            self.hist.zero_()
        st = self.status.numpy()
        st[Status.STEPS] = 0
        st[Status.REBUILD] = 1
        self.status.assign(st)
        self._steps = 0
        self._graph = None
        if self.health is not None:
            self.health.baseline()  # the energy reference of the relaxed state
        log.info("wdem: overlaps resolved in %d steps", done)
        return done

