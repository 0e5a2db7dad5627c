"""The contact-law descriptions, gathered for import: each lives in its law's module.

- :class:`ContactModel`: LS-DYNA's linear law, ``*CONTROL_DISCRETE_ELEMENT``
  (:mod:`wdem.interactions.linear`).

The protocol every law follows: :mod:`wdem.interactions.law`.
"""

from .interactions.law import ContactLaw
from .interactions.linear import ContactModel

__all__ = ["ContactLaw", "ContactModel"]
