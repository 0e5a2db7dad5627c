"""Particle state layout: array-of-structures device arrays (``wp.struct``).

Two structs per precision and degree-of-freedom set:

- ``State`` (double-buffered, rewritten every step): position ``x`` [length],
  velocity ``v`` [length/time] and, for rotational scenes (FRIC > 0), angular
  velocity ``w`` [1/time]. A central-force scene (FRIC = 0) has no ``w`` at all.
- ``Props`` (constant): radius [length], inverse mass [1/mass] (0 for fixed
  spheres, which then act with infinite mass), inverse moment of inertia
  [1/(mass length^2)] (rotational scenes only), the per-sphere material fields of the
  scene's contact law (:mod:`wdem.interactions.law`; the linear law's ``kr = kappa r``
  [force/length], the stiffness scale of paper eq. 3) and, in scenes with several parts,
  ``part``, the sphere's row in the per-pair parameter table; in scenes with sources or an
  active region, ``flags`` (:class:`ParticleFlags`: a free pool slot, a frozen sphere).

Masses and inertias follow paper eq. 1 unless given explicitly.
"""


from dataclasses import dataclass
from enum import IntFlag
from functools import lru_cache

import numpy as np
import warp as wp

__all__ = ["ParticleFlags", "ParticleTypes", "make_struct", "particle_types", "pack_particles", "particle_functions"]


class ParticleFlags(IntFlag):
    """Bits of ``Props.flags`` (scenes with a particle pool): a sphere with any bit set takes no
    part in contact search or motion."""

    FREE = 1  # an empty pool slot (radius 0, parked beyond the domain)
    FROZEN = 2  # frozen by the active region (``outside="freeze"``): kept, with its properties, for output

PRECISIONS = {"float32": wp.float32, "float64": wp.float64}


@dataclass(frozen=True)
class ParticleTypes:
    """Warp types of one specialisation: scalar ``F``, vector ``V``, structs ``State`` and ``Props``."""

    precision: str
    rotational: bool
    F: type
    V: type
    State: type
    Props: type
    flags: bool = False  # Props has the ParticleFlags field
    tag: str = ""  # the specialisation's name suffix (structs derived from these types carry it)

    @property
    def np_float(self):
        return np.float32 if self.precision == "float32" else np.float64


def make_struct(name: str, fields: dict, module: str = __name__) -> type:
    """A ``wp.struct`` named ``name`` with the given fields (name -> Warp type), built at run time
    (the factories specialise structs on precision and features)."""
    cls = type(name, (), {"__annotations__": dict(fields)})
    cls.__qualname__ = name
    cls.__module__ = module
    return wp.struct(cls)


@lru_cache(maxsize=None)
def particle_types(precision: str, rotational: bool, law_fields: tuple[str, ...] = ("kr",),
                   part: bool = False, flags: bool = False) -> ParticleTypes:
    """The (cached) Warp types for a precision ("float32"/"float64"), DOF set, the contact law's
    per-sphere fields (scalars of the precision), whether spheres carry a part index and
    whether they carry :class:`ParticleFlags` (pool scenes)."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {sorted(PRECISIONS)}, got {precision!r}")
    F = PRECISIONS[precision]
    V = wp.types.vector(3, F)
    tag = f"{'f32' if F is wp.float32 else 'f64'}_{'rot' if rotational else 'pt'}_{'_'.join(law_fields)}"
    if part:
        tag += "_part"
    if flags:
        tag += "_flags"
    state_fields = {"x": V, "v": V}
    props_fields = {"radius": F, "inv_mass": F}
    if rotational:
        state_fields["w"] = V
        props_fields["inv_inertia"] = F
    for name in law_fields:
        props_fields[name] = F
    if part:
        props_fields["part"] = wp.int32
    if flags:
        props_fields["flags"] = wp.int32
    State = make_struct(f"ParticleState_{tag}", state_fields)
    Props = make_struct(f"ParticleProps_{tag}", props_fields)
    return ParticleTypes(precision, rotational, F, V, State, Props, flags, tag)


def pack_particles(types: ParticleTypes, spheres: dict[str, np.ndarray], device, law_values: dict[str, np.ndarray],
                   part: np.ndarray | None = None) -> tuple[wp.array, wp.array]:
    """Host sphere arrays (see :meth:`wdem.Scene.sphere_arrays`) and the law's per-sphere values
    -> device ``State`` and ``Props`` arrays."""
    n = spheres["position"].shape[0]
    state_np = np.zeros(n, dtype=types.State.numpy_dtype())
    props_np = np.zeros(n, dtype=types.Props.numpy_dtype())
    fixed = spheres["fixed"]
    state_np["x"] = spheres["position"]
    state_np["v"] = np.where(fixed[:, None], 0.0, spheres["velocity"])
    props_np["radius"] = spheres["radius"]
    props_np["inv_mass"] = np.where(fixed, 0.0, 1.0 / spheres["mass"])
    for name, values in law_values.items():
        props_np[name] = values
    if part is not None:
        props_np["part"] = part
    if types.flags:
        props_np["flags"] = np.where(spheres["radius"] == 0.0, int(ParticleFlags.FREE), 0)
    if types.rotational:
        state_np["w"] = np.where(fixed[:, None], 0.0, spheres["angular_velocity"])
        props_np["inv_inertia"] = np.where(fixed, 0.0, 1.0 / spheres["inertia"])
    state = wp.array(state_np, dtype=types.State, device=device)
    props = wp.array(props_np, dtype=types.Props, device=device)
    return state, props


@lru_cache(maxsize=None)
def particle_functions(types: ParticleTypes):
    """Warp functions on a sphere's ``Props``: ``takes_part(p)`` (no flag set: not a free slot, not
    frozen) and ``moves(p)`` (takes part and has a finite mass)."""
    from types import SimpleNamespace

    Props = types.Props
    zero = types.F(0.0)
    has_flags = types.flags

    @wp.func
    def takes_part(p: Props):
        ok = True
        if wp.static(has_flags):
            ok = p.flags == 0
        return ok

    @wp.func
    def moves(p: Props):
        return p.inv_mass > zero and takes_part(p)

    out = SimpleNamespace()
    out.takes_part = takes_part
    out.moves = moves
    return out
