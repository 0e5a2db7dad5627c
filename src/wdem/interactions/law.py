r"""The contact-law protocol: what a law provides, and how kernels are generated from it.

A contact law is one module (:mod:`wdem.interactions.linear`, the LS-DYNA linear law;
:mod:`wdem.interactions.hertz_mindlin`) holding a frozen dataclass that subclasses
:class:`ContactLaw`. The description side (host, numpy) gives:

- ``params_struct(F)`` and ``params(F)``: the law's runtime parameter struct (changing
  values needs no recompilation) and its values for this description;
- ``sphere_fields(F)`` / ``sphere_values(radius, materials, material)``: the per-sphere
  material fields the law needs in the particle ``Props`` struct (e.g. ``kr = kappa r``, or
  Hertz's ``(1 - nu^2) / E``), and their values;
- ``material_fields(F)`` / ``material_values(material)``: per-material constants from which a
  source fills a new sphere's fields on the device (``init_sphere``);
- ``wall_params(coupling, F)``: the parameters against a mesh wall or beam of a
  :class:`wdem.SurfaceCoupling` (``*DEFINE_DE_TO_SURFACE_COUPLING``);
- ``critical_time_step(spheres, materials, wall_scale)`` [time] and ``normal_restitution()``;
- ``compile_options()``: what changes the generated code (beyond the shared flags); every law
  has ``scheme`` (``"resolved"``: contact onset and release resolved inside the step, the
  default; ``"plain"``: LS-DYNA's scheme, :mod:`wdem.interactions.mechanics`).

The device side, ``make_functions(types, key)`` (cached), returns Warp functions used by the
step, plane, mesh-wall and beam kernels through ``wp.static``:

- ``pair(n, d, v_rel, w_rel, m_eff, inv_m, inv_m_t, r_eff, inv_i_sum, p_i, p_j, hist, prm, dt)
  -> (force_i, friction_force, rolling_torque_i, hist_new)`` (rotational scenes) and
  ``pair_central(n, d, v_rel, m_eff, inv_m, r_eff, p_i, p_j, prm, dt) -> F_n`` and
  ``pair_central_h(..., p_j, hist, prm, dt) -> (F_n, hist_new)`` (the same with the contact's
  history, which the resolved scheme needs: the step calls this one);
- ``wall(n, d, v_rel, w_rel, m, inv_m, inv_m_t, r, inv_i_share, p, hist, prm, dt)`` and
  ``wall_central(n, d, v_rel, m, inv_m, r, p, prm, dt)`` (and ``wall_central_h``): the same for a wall (a body of
  infinite radius and mass; planes, meshes and beams all call these);
- ``init_sphere(p, r, row) -> Props``: the law's fields of a sphere of radius ``r`` made on
  the device from a material row.

Every parameter struct has the fields the shared mechanics and add-on forces read:
``fric``, ``fricr``, ``rdamp`` (rolling, :mod:`wdem.interactions.mechanics`) and ``gamma``,
``cos_ang``, ``vfac``, ``crit`` (capillary bridges, :mod:`wdem.interactions.capillary`).

Several laws in one scene (per part, ``*DEFINE_DE_BY_PART``) must be of one class and share
the compiled options; they differ in parameter values, which the kernels look up per pair
from a small table (:func:`mixed` gives the rule for a pair of different parts).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass

import numpy as np

__all__ = ["ContactLaw", "LawKey", "LawFunctions", "mixed", "law_functions"]


def num(cls: str, name: str, value) -> float:
    """``value`` as a finite float, or a ``TypeError``/``ValueError`` naming the field."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{cls}.{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{cls}.{name} must be finite, got {value!r}")
    return v


@dataclass(frozen=True)
class LawKey:
    """What a law's generated code is specialised on (hashable: kernels are cached on it)."""

    law: type  # the ContactLaw subclass; its make_functions builds the Warp functions
    clamp: bool  # total normal force clamped at zero
    rolling: bool  # rolling resistance compiled (FRICR > 0 somewhere)
    epsd: bool  # EPSD rolling model (rolling spring in the history)
    cap: bool  # capillary bridges
    options: tuple = ()  # the law's own compile options


class ContactLaw:
    """Base class of the contact-law descriptions (frozen dataclasses).

    Subclasses declare the shared fields ``fric``, ``fricr``, ``rolling``,
    ``rolling_damping``, ``cap``, ``gamma``, ``capvol``, ``capang`` and ``clamp_normal``
    (see :class:`wdem.ContactModel` for their meaning) and implement the protocol of the
    module notes.
    """

    family = "law"

    # ---------------------------------------------------------------- shared validation
    def _set(self, name: str, value) -> None:
        object.__setattr__(self, name, value)

    def _validate_shared(self) -> None:
        c = type(self).__name__
        for name in ("fric", "fricr", "gamma", "capvol", "capang", "rolling_damping"):
            self._set(name, num(c, name, getattr(self, name)))
        if self.rolling not in ("constant", "epsd"):
            raise ValueError(f"{c}.rolling must be 'constant' or 'epsd', got {self.rolling!r}")
        if self.scheme not in ("resolved", "plain"):
            raise ValueError(f"{c}.scheme must be 'resolved' (contact onset and release resolved inside the "
                             f"step, second order) or 'plain' (LS-DYNA's scheme), got {self.scheme!r}")
        if not 0.0 <= self.rolling_damping <= 1.0:
            raise ValueError(f"{c}.rolling_damping is a ratio of critical damping and must lie in [0, 1], got "
                             f"{self.rolling_damping!r}")
        if self.fric < 0.0:
            raise ValueError(f"{c}.fric must be >= 0, got {self.fric!r}")
        if self.fricr < 0.0:
            raise ValueError(f"{c}.fricr must be >= 0, got {self.fricr!r}")
        if not isinstance(self.clamp_normal, (bool, np.bool_)):
            raise TypeError(f"{c}.clamp_normal must be True or False, got {self.clamp_normal!r}")
        self._set("clamp_normal", bool(self.clamp_normal))
        if self.cap not in (0, 1):
            raise ValueError(f"{c}.cap must be 0 or 1, got {self.cap!r}")
        if self.cap == 1:
            if self.gamma < 0.0:
                raise ValueError(f"{c}: gamma (surface tension) must be >= 0 with cap=1, got {self.gamma!r}")
            if self.capvol <= 0.0:
                raise ValueError(f"{c}: capvol must be > 0 with cap=1 (the liquid-bridge volume factor of eq. 7), "
                                 f"got {self.capvol!r}")
            if self.capang < 0.0:
                raise ValueError(f"{c}: capang (contact angle, radians) must be >= 0, got {self.capang!r}")
            if self.capang > math.pi / 2:
                warnings.warn(
                    f"{c}: capang = {self.capang!r} rad is more than pi/2, so cos(capang) < 0 and the "
                    "bridge would push the spheres apart; it looks like degrees: give radians, e.g. "
                    f"capang={math.radians(self.capang):.4g} for {self.capang!r} degrees",
                    stacklevel=4,
                )

    # ---------------------------------------------------------------- flags
    @property
    def rotational(self) -> bool:
        """True when spheres carry rotational degrees of freedom (FRIC > 0)."""
        return self.fric > 0.0

    @property
    def has_rolling(self) -> bool:
        """True when a rolling-resistance torque is computed (FRIC > 0 and FRICR > 0)."""
        return self.fric > 0.0 and self.fricr > 0.0

    @property
    def capillary(self) -> bool:
        """True when liquid bridges are computed (CAP = 1)."""
        return self.cap == 1

    @property
    def epsd(self) -> bool:
        """True when the EPSD rolling model (with its per-contact rolling spring) is compiled."""
        return self.has_rolling and self.rolling == "epsd"

    def bridge_volume(self, r1, r2):
        """Liquid-bridge volume (paper eq. 7) ``4/3 pi (r1^3 + r2^3) CAPVOL / 10`` [length^3]."""
        return 4.0 / 3.0 * math.pi * (r1**3 + r2**3) * self.capvol / 10.0

    def rupture_distance(self, r1, r2):
        """Rupture gap (paper eq. 8) ``s_crit = (1 + CAPANG / 2) V^(1/3)`` [length]."""
        return (1.0 + 0.5 * self.capang) * self.bridge_volume(r1, r2) ** (1.0 / 3.0)

    # ---------------------------------------------------------------- protocol
    def compile_options(self) -> tuple:
        """Law-specific options that change the generated code (default none)."""
        return ()

    def key(self, rolling: bool | None = None, epsd: bool | None = None, cap: bool | None = None) -> LawKey:
        """The specialisation key of this description (flags may be widened by the scene)."""
        return LawKey(type(self), self.clamp_normal, self.has_rolling if rolling is None else rolling,
                      self.epsd if epsd is None else epsd, self.capillary if cap is None else cap,
                      self.compile_options())

    def shared_params(self, prm, F) -> None:
        """Fill the shared fields of a parameter struct (rolling, capillarity)."""
        prm.fric = F(self.fric)
        prm.fricr = F(self.fricr)
        prm.rdamp = F(self.rolling_damping)
        prm.gamma = F(self.gamma)
        prm.cos_ang = F(math.cos(self.capang))
        prm.vfac = F(4.0 / 3.0 * math.pi * self.capvol / 10.0)
        prm.crit = F(1.0 + 0.5 * self.capang)

    @staticmethod
    def coupling_friction(prm, coupling, F) -> None:
        """A mesh wall's FRICS (Coulomb) and FRICD (rolling resistance, no EPSD damping) into ``prm``."""
        prm.fric = F(coupling.fric_s)
        prm.fricr = F(coupling.fric_d)
        prm.rdamp = F(0.0)

    def normal_restitution(self) -> float | None:
        """Normal coefficient of restitution of an isolated impact, where the law has a closed
        mapping (None otherwise)."""
        return None

    def wall_overlap(self, force, radius, material, materials):
        """Elastic overlap [length] of spheres of radius ``radius`` [length] and material indices
        ``material`` (into ``materials``) pressed against a rigid wall by a steady normal force
        ``force`` [force] (numpy arrays); None where the law has no closed form. Used by the
        build-time soft-sphere check (:mod:`wdem.health`)."""
        return None

    def elastic_energy(self, overlap, radius, material, materials):
        """Elastic energy [energy] of a wall contact at ``overlap`` [length] (numpy arrays, as
        :meth:`wall_overlap`); an upper bound for a pair of the same spheres. None where unknown."""
        return None

    def stiffness_hint(self, factor: float) -> str:
        """What to change so that static overlaps shrink by ``factor`` (< 1) [-]: a sentence."""
        return f"Make the contact stiffer (overlaps must shrink by a factor {factor:.3g})."

    def describe(self) -> str:
        return repr(self)


def _same_compiled(a: ContactLaw, b: ContactLaw, where: str) -> None:
    if type(a) is not type(b):
        raise TypeError(f"{where}: one scene uses one contact-law class; got {type(a).__name__} and "
                        f"{type(b).__name__} (give every part the same law with its own parameters)")
    for name in ("clamp_normal", "rolling", "cap"):
        if getattr(a, name) != getattr(b, name) and not (name == "rolling" and not (a.has_rolling and b.has_rolling)):
            raise ValueError(f"{where}: parts of one scene must agree on {name} ({getattr(a, name)!r} vs "
                             f"{getattr(b, name)!r}); it changes the compiled kernels")
    if a.compile_options() != b.compile_options():
        raise ValueError(f"{where}: parts of one scene must agree on {a.compile_options()} vs {b.compile_options()} "
                         "(compiled options of the law)")


def check_compatible(laws, where: str = "Scene") -> None:
    """Raise unless the laws can share one set of kernels (same class and compiled options)."""
    laws = list(laws)
    for other in laws[1:]:
        _same_compiled(laws[0], other, where)


def mixed(a: ContactLaw, b: ContactLaw) -> ContactLaw:
    """The law of a contact between a sphere of part A (law ``a``) and one of part B (``b``).

    LS-DYNA's manual gives no rule for ``*DEFINE_DE_BY_PART`` parts of different parameters in
    contact, so wdem takes, for every numeric parameter, the arithmetic mean of the two parts'
    values: it is symmetric (the force on i is minus the force on j), it reduces to the part's
    own law for like pairs, and it is continuous in both. Stiffness is mixed physically by the
    law itself (eq. 3's series springs, or Hertz's effective moduli from each sphere's
    material). Override a pair with :meth:`wdem.Scene.set_pair_contact`.
    """
    _same_compiled(a, b, "mixed contact")
    if a == b:
        return a
    values = {}
    for f in dataclasses.fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(va, bool) or isinstance(vb, bool) or not isinstance(va, (int, float)):
            values[f.name] = va if va is not None else vb
        elif va is None or vb is None:
            values[f.name] = va if vb is None else vb
        else:
            values[f.name] = 0.5 * (float(va) + float(vb)) if f.name != "cap" else va
    return type(a)(**values)


@dataclass(frozen=True)
class LawFunctions:
    """What ``make_functions`` returns: the law's structs and Warp functions (module notes)."""

    Params: type  # runtime parameter struct
    Row: type  # per-material constants (sources fill new spheres from them)
    H: type  # per-contact history
    pair: object
    pair_central: object
    wall: object
    wall_central: object
    init_sphere: object
    # with their contact history (the resolved scheme's rate memory): -> (F_n, hist_new)
    pair_central_h: object = None  # (n, d, v_rel, m_eff, inv_m, r_eff, p_i, p_j, hist, prm, dt)
    wall_central_h: object = None  # (n, d, v_rel, m, inv_m, r, p, hist, prm, dt)


_cache: dict = {}


def law_functions(types, key: LawKey):
    """The (cached) Warp functions of a law specialisation (see the module notes)."""
    k = (types, key)
    if k not in _cache:
        _cache[k] = key.law.make_functions(types, key)
    return _cache[k]
