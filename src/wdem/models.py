"""Interaction models: the fields of LS-DYNA's ``*CONTROL_DISCRETE_ELEMENT``.

These are pure-Python, validated descriptions. The physics they switch on is
documented where it is computed: :mod:`wdem.interactions.particle_particle`.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

__all__ = ["ContactModel"]


def _num(cls: str, name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{cls}.{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{cls}.{name} must be finite, got {value!r}")
    return v


@dataclass
class ContactModel:
    """Particle-particle contact, after ``*CONTROL_DISCRETE_ELEMENT`` (paper section 2.2).

    Args:
        ndamp: NDAMP, normal damping as a ratio of critical damping [-], in [0, 1] (eq. 5).
        tdamp: TDAMP, tangential damping as a ratio of critical damping [-], in [0, 1].
        fric: FRIC (newer manuals: FRICS), Coulomb friction coefficient [-], >= 0.
            ``fric = 0`` makes a central force system: spheres have 3 translational
            degrees of freedom only and no rotational state is stored.
        fricr: FRICR, rolling-resistance coefficient [-], >= 0 (needs ``fric > 0``).
        normk: NORMK. > 0: scale factor of the stiffness from the bulk moduli (eq. 3);
            < 0: ``|normk|`` is the normal stiffness itself [force/length]. Default 0.01.
        sheark: SHEARK, tangential stiffness as a fraction of the normal one [-], > 0.
        cap: CAP, 1 switches capillary bridges on (wet particles).
        mxnsc: MXNSC, kept for deck compatibility (LS-DYNA's maximum number of
            contacts per sphere); wdem's neighbour lists grow as needed.
        gamma: GAMMA, liquid surface tension [force/length] (CAP = 1).
        capvol: CAPVOL, liquid-bridge volume factor [-] (eq. 7).
        capang: CAPANG, contact angle [radians] (eqs. 8, 9).
        rolling: rolling-resistance model: ``"constant"`` (a constant torque FRICR F_n R*
            opposing the relative spin, limited so as not to reverse it) or ``"epsd"``
            (elastic-plastic spring-dashpot, which holds resting piles still).
        rolling_damping: EPSD rolling damping ratio [-], in [0, 1].
        clamp_normal: if True (default) the total normal force spring + dashpot is
            clamped at zero: the dashpot never pulls spheres together. If False the
            linear spring-dashpot acts for as long as the spheres overlap.
        frics: alias of ``fric`` (newer manuals' name).

    Unknown keywords raise ``TypeError``.
    """

    ndamp: float = 0.0
    tdamp: float = 0.0
    fric: float = 0.0
    fricr: float = 0.0
    normk: float = 0.01
    sheark: float = 2.0 / 7.0
    cap: int = 0
    mxnsc: int = 0
    gamma: float = 0.0
    capvol: float = 0.0
    capang: float = 0.0
    clamp_normal: bool = True
    rolling: str = "constant"
    rolling_damping: float = 0.3
    frics: float | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        c = "ContactModel"
        if self.frics is not None:
            frics = _num(c, "frics", self.frics)
            if self.fric not in (0.0, frics):
                raise ValueError(f"{c}: give fric or its alias frics, not both ({self.fric!r} vs {self.frics!r})")
            self.fric = frics
            self.frics = None
        for name in ("ndamp", "tdamp", "fric", "fricr", "normk", "sheark", "gamma", "capvol", "capang",
                     "rolling_damping"):
            setattr(self, name, _num(c, name, getattr(self, name)))
        if self.rolling not in ("constant", "epsd"):
            raise ValueError(f"{c}.rolling must be 'constant' or 'epsd', got {self.rolling!r}")
        for name in ("ndamp", "tdamp", "rolling_damping"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{c}.{name} is a ratio of critical damping and must lie in [0, 1], got {v!r}")
        if self.fric < 0.0:
            raise ValueError(f"{c}.fric must be >= 0, got {self.fric!r}")
        if self.fricr < 0.0:
            raise ValueError(f"{c}.fricr must be >= 0, got {self.fricr!r}")
        if self.normk == 0.0:
            raise ValueError(f"{c}.normk must be > 0 (scale factor) or < 0 (absolute stiffness), not 0")
        if self.sheark <= 0.0:
            raise ValueError(f"{c}.sheark must be > 0, got {self.sheark!r}")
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
                    f"ContactModel: capang = {self.capang!r} rad is more than pi/2, so cos(capang) < 0 and the "
                    "bridge would push the spheres apart; it looks like degrees: give radians, e.g. "
                    f"capang={math.radians(self.capang):.4g} for {self.capang!r} degrees",
                    stacklevel=3,
                )
        if self.fric == 0.0 and (self.fricr > 0.0 or self.tdamp > 0.0):
            warnings.warn(
                "ContactModel: fric=0 makes a central force system (3 DOF per sphere); "
                "tdamp and fricr have no effect without friction",
                stacklevel=3,
            )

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

    def bridge_volume(self, r1, r2):
        """Liquid-bridge volume (eq. 7) ``4/3 pi (r1^3 + r2^3) CAPVOL / 10`` [length^3]."""
        return 4.0 / 3.0 * math.pi * (r1**3 + r2**3) * self.capvol / 10.0

    def rupture_distance(self, r1, r2):
        """Rupture gap (eq. 8) ``s_crit = (1 + CAPANG / 2) V^(1/3)`` [length]."""
        return (1.0 + 0.5 * self.capang) * self.bridge_volume(r1, r2) ** (1.0 / 3.0)

    @property
    def epsd(self) -> bool:
        """True when the EPSD rolling model (with its per-contact rolling spring) is compiled."""
        return self.has_rolling and self.rolling == "epsd"
