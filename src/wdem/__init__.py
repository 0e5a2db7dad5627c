"""wdem: the discrete element method on NVIDIA Warp.

Loose and bonded spheres with the LS-DYNA DEM feature set, on CPU and CUDA. Build a :class:`Scene`, compile it with :meth:`Scene.build`, step
the returned :class:`Simulation`.

    import wdem
    mat = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)
    contact = wdem.ContactModel(ndamp=0.7, tdamp=0.4, fric=0.41, fricr=0.001)
    scene = wdem.Scene(gravity=(0.0, 0.0, -9.81), contact=contact)
    scene.add_spheres(positions, radii, material=mat)
    scene.add_plane(point=(0, 0, 0), normal=(0, 0, 1))
    sim = scene.build(device="cpu")
    sim.run(duration=0.1)

Warp's console output (its banner, one line per module load) is off from ``import wdem``
on; :func:`verbose` switches it back on (or set ``WDEM_VERBOSE=1``).
"""

import os as _os

import warp as _wp

_WARP_LOG_LEVEL = _wp.config.log_level


def verbose(on: bool = True) -> None:
    """Show (``on``) or hide Warp's console output: its start-up banner and module-load lines
    (``warp.config.quiet``, ``warp.config.log_level``). wdem's own messages go through
    :mod:`logging` (logger ``"wdem"``)."""
    _wp.config.quiet = not bool(on)
    _wp.config.log_level = _WARP_LOG_LEVEL if on else max(_WARP_LOG_LEVEL, _wp.LOG_WARNING)


verbose(_os.environ.get("WDEM_VERBOSE", "") not in ("", "0"))


from .bonds import ElasticBond, ParallelBond
from .curves import Curve
from .materials import Material
from .models import ContactModel, HertzMindlin
from .ordering import spatial_order
from .scene import Plane, Scene
from .simulation import Simulation
from .batch import Batch, BatchSimulation
from .structures import RigidMotion, SurfaceCoupling
from .timestep import critical_time_step
from . import packing

__version__ = "0.1.0"



def resume(directory, device: str | None = None):
    """The simulation of the newest checkpoint in ``directory`` (written by ``sim.run(duration,
    checkpoint_every=[time], checkpoint_dir=directory)``), rebuilt and loaded: stepping on
    continues bit for bit like the uninterrupted run on the same device
    (:func:`wdem.io.checkpoint.resume`)."""
    from .io.checkpoint import resume as _resume

    return _resume(directory, device)


_LAZY = ("analysis", "io", "presets", "newton", "lsdyna", "bonds", "emitters", "coupling", "interactions", "health", "study", "calibrate")


def __getattr__(name: str):
    """Subpackages are imported on first use (``wdem.analysis``, ``wdem.io``, ``wdem.presets``,
    ``wdem.newton``, ``wdem.lsdyna``, ...), so that ``import wdem`` needs only Warp and numpy."""
    if name in _LAZY:
        import importlib

        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'wdem' has no attribute {name!r}")


__all__ = ["analysis", "verbose", "resume", "Batch", "BatchSimulation", "ContactModel", "Curve", "ElasticBond", "HertzMindlin", "Material", "ParallelBond", "Plane", "RigidMotion", "Scene",
           "Simulation", "SurfaceCoupling", "critical_time_step", "spatial_order", "__version__"]
