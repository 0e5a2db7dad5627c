"""How a feature joins the step pipeline: the :class:`Feature` hooks and the :class:`StepContext`.

A feature is everything beside the particle-particle contact kernel that takes part in a
step: mesh walls and beams (:mod:`wdem.coupling.walls`), bonds (:mod:`wdem.bonds.system`),
sources and the active region (:mod:`wdem.emitters.pool`), orientation tracking
(:mod:`wdem.orientation`), and whatever comes next (a structural solver's coupling). The
simulation keeps them in one list, ``sim.features``, and calls each hook of each feature in
that order; a step reads, in :meth:`wdem.Simulation.step`'s terms:

1. ``before_step(src)``: every step, before the rebuild decision (a source injects);
2. if a rebuild is due (device-side condition): ``before_rebuild(src)`` (slots are freed and
   retired), then the pair lists are rebuilt, then ``after_rebuild(src)`` (wall candidates);
3. ``accumulate(src)``: add forces and torques into ``ctx.forces`` / ``ctx.torques``
   (walls, bonds); the step kernel then adds them to the contact forces and integrates;
4. ``after_step(dst)``: after the integration (tied spheres follow their wall, orientations).

On several CPU threads (:mod:`wdem.simulation.threads`) the last feature that adds forces may
run its per-sphere work on the threads, beside the contact pass: if its ``splits`` is True, the
step calls ``accumulate_head(src)`` on one thread where ``accumulate`` would run,
``accumulate_part(src, k, parts)`` on thread ``k`` during the pair pass (each share writes only
its own spheres), and ``accumulate_tail(src)`` on one thread after the passes. ``accumulate``
must equal head, the parts in order, then tail, to the last bit.

Between chunks of steps the host reads the status words once and calls
``check_status(status)`` of every feature: a feature whose buffer overflowed grows it and
returns True, and the steps since the overflow are redone (results bitwise equal to a run
that never overflowed). ``host_step(step)`` runs on the host before each step for features
with ``needs_host`` (a wall driven by a Python callable): no CUDA graph then.

Re-sorting: with ``Scene.build(sort_every=...)`` the spheres move to new slots every so many
steps (:mod:`wdem.simulation.reorder`); ``reorder(perm, inv)`` moves a feature's per-sphere
state with them, and only features with ``supports_reorder`` may join such a simulation.

Slots: in scenes with sources a retired sphere's slot is reused. ``reset_slots(slots, count)``
is launched after each retirement with the freed slots; a feature with per-sphere state
clears it there (bonds break, orientations reset), so every feature combines with sources.

All hooks receive only device arrays; everything else a feature needs comes from the
:class:`StepContext` (``sim.context``) and the public attributes of the simulation. Kernels are
launched inside CUDA graph capture: a hook must not read device memory on the host.
"""

from __future__ import annotations

import numpy as np
import warp as wp

__all__ = ["Feature", "StepContext"]


class Feature:
    """Base class of the step pipeline's features: every hook is a no-op unless overridden."""

    #: a label for messages
    name = "feature"
    #: True: ``host_step`` must run before every step (no CUDA graph)
    needs_host = False
    #: True: :meth:`reorder` moves this feature's per-sphere state (``Scene.build(sort_every=...)``)
    supports_reorder = False
    #: True: ``accumulate`` runs in shares on the CPU step's threads (head, parts, tail; see above)
    splits = False

    def before_step(self, src: wp.array) -> None:
        """Every step, before the rebuild decision; ``src`` the state of this step."""

    def before_rebuild(self, src: wp.array) -> None:
        """First thing in a list rebuild."""

    def after_rebuild(self, src: wp.array) -> None:
        """Last thing in a list rebuild (the pair rows and ``sim.deg`` are new)."""

    def accumulate(self, src: wp.array) -> None:
        """Add this feature's forces and torques into ``ctx.forces`` and ``ctx.torques``."""

    def accumulate_head(self, src: wp.array) -> None:
        """With ``splits``: what ``accumulate`` does before its shares, on one thread."""
        self.accumulate(src)

    def accumulate_part(self, src: wp.array, part: int, parts: int) -> None:
        """With ``splits``: share ``part`` of ``parts`` of ``accumulate``'s per-sphere work."""

    def accumulate_tail(self, src: wp.array) -> None:
        """With ``splits``: what ``accumulate`` does after its shares (reductions), on one thread."""

    def after_step(self, dst: wp.array) -> None:
        """After the integration; ``dst`` the state of the next step."""

    def host_step(self, step: int) -> None:
        """On the host, before step ``step`` (only with ``needs_host``)."""

    def reset_slots(self, slots: wp.array, counters: wp.array, count_index: int) -> None:
        """Clear per-sphere state of the freed slots ``slots[:counters[count_index]]``."""

    def reorder(self, perm: wp.array, inv: wp.array) -> None:
        """The spheres were re-sorted (:mod:`wdem.simulation.reorder`): new slot ``k`` holds the
        sphere of old slot ``perm[k]``, old slot ``i`` is now slot ``inv[i]`` (int32 device arrays).
        Move per-sphere arrays (``wdem.simulation.reorder.permute``) and rename stored sphere
        indices (``rename``); set ``supports_reorder = True`` once this is done."""
        raise NotImplementedError(f"feature {self.name!r} does not support re-sorting the spheres")

    def lists_changed(self) -> None:
        """The pair lists changed kind while running (fast lists switched on or off,
        :meth:`wdem.Simulation.enable_fast_lists`, :meth:`~wdem.Simulation.disable_fast_lists`): from
        now on each sphere's rebuild threshold is ``skin / 2`` plus its margin
        (``sim.context.margins``), or ``skin / 2`` alone. Re-specialise kernels that depend on which."""

    def check_status(self, status: np.ndarray) -> bool:
        """After a host read of the status words: return True if this feature grew a buffer that
        overflowed (the steps since are then redone)."""
        return False

    def checkpoint_arrays(self) -> dict:
        """Device arrays (unique names) that, with the simulation's own, determine every later step."""
        return {}

    def device_bytes(self) -> int:
        """Device memory held by this feature [bytes]."""
        return int(sum(a.capacity for a in self.checkpoint_arrays().values()))


class StepContext:
    """What a feature's kernels need from the simulation, as a live view (``sim.context``).

    Attributes (device values of the simulation's precision ``F``):
        dt: the time step [time], a Warp scalar.
        status: the int32 status words (:class:`wdem.neighbors.Status`).
        forces, torques: per-sphere accumulators [force], [force length] that features add into
            in ``accumulate`` and the step kernel adds to the contact forces. They are zero when
            the first feature's ``accumulate`` runs (cleared after use, or on the gather (CUDA's)
            schedule by a memset just before): add only there (``torques`` has one entry in
            central-force scenes).
        params: the contact parameters of a one-part scene (the scene's law otherwise).
        half_skin_sq: the safe-mode rebuild threshold ``(skin / 2)^2`` [length^2].
        margins: with fast lists (``Scene.build(fast_skin=...)``, :mod:`wdem.neighbors`) each sphere's
            extra list margin [length] since the last build (its threshold is ``skin / 2`` plus it);
            otherwise a one-element placeholder.
        r_max: the largest radius [length]; list_skin: the pair lists' reach beyond contact
            [length] (the skin plus any capillary rupture gap).
        grid: the hash grid of the last rebuild (sources query it).
        np_float: the numpy dtype of the precision.
    """

    def __init__(self, sim) -> None:
        self._sim = sim

    @property
    def dt(self):
        return self._sim._dt_w

    @property
    def status(self) -> wp.array:
        return self._sim.status

    @property
    def forces(self) -> wp.array:
        return self._sim._f_acc

    @property
    def torques(self) -> wp.array:
        return self._sim._t_acc

    @property
    def params(self):
        return self._sim._params

    @property
    def half_skin_sq(self):
        return self._sim._half_skin_sq

    @property
    def margins(self) -> wp.array:
        return self._sim._margin

    @property
    def r_max(self) -> float:
        return self._sim._r_max

    @property
    def list_skin(self) -> float:
        return self._sim._list_skin

    @property
    def grid(self):
        return self._sim._grid

    @property
    def np_float(self):
        return self._sim._np_float

    def reset_word(self, index: int) -> None:
        """Launch the one-thread kernel that zeroes status word ``index`` (graph-safe)."""
        sim = self._sim
        wp.launch(sim._nk.reset_word, 1, [sim.status, index], device=sim.device)
