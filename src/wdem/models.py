"""The contact-law descriptions, gathered for import: each lives in its law's module.

- :class:`ContactModel`: LS-DYNA's linear law, ``*CONTROL_DISCRETE_ELEMENT``
  (:mod:`wdem.interactions.linear`).
- :class:`HertzMindlin`: Hertz-Mindlin with history, damping from a restitution
  (:mod:`wdem.interactions.hertz_mindlin`).

The protocol every law follows: :mod:`wdem.interactions.law`.
"""

from .interactions.law import ContactLaw
from .interactions.hertz_mindlin import HertzMindlin
from .interactions.linear import ContactModel

__all__ = ["ContactLaw", "ContactModel", "HertzMindlin"]
