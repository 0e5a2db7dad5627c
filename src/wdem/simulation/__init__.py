"""The compiled simulation: device arrays and the step pipeline.

One job per module: :mod:`.core` (the :class:`Simulation` facade users see and its set-up),
:mod:`.lists` (neighbour search), :mod:`.pipeline` (compile, launch, CUDA graphs, status,
the integration API), :mod:`.runner` (``run``, outputs, overlap relaxation) and :mod:`.frames`
(one device-to-host copy per frame).

Per step, on the device and without host synchronisation:

1. ``pre_step`` (one thread): step counter, periodic rebuild flag (BSORT), halt on a
   non-finite state.
2. ``capture_if(REBUILD)``: rebuild the candidate-pair lists (:mod:`wdem.neighbors`):
   cell grid (fixed-capacity bins), count, row placement (atomic counter), fill with history
   carried over.
3. ``step``: forces and integration, ``src -> dst`` (:mod:`wdem.step`): a per-sphere gather
   over full lists (CUDA), or a pair pass over half lists plus ``integrate`` (CPU).

The loop is captured into a graph of ``graph_steps`` steps and replayed: a CUDA graph
(conditional nodes for step 2) on CUDA; on the CPU Warp records the launches and replays
them natively, which removes the Python cost of each launch (tens of microseconds, more than
the kernels themselves take for a few thousand spheres). The host looks at the small status
array only every ``check_interval`` steps, to grow a list that overflowed (the steps it could not take are redone) or
to stop with the step and sphere index of a non-finite state.
"""

from .core import Simulation
from .pipeline import SimStats

__all__ = ["Simulation", "SimStats"]
