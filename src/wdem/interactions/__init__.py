"""Contact laws and the forces of each interaction family; each module documents its physics.

- :mod:`wdem.interactions.law`: the contact-law protocol (what a law provides; kernels are
  generated from it) and the rule for pairs of different parts.
- :mod:`wdem.interactions.linear`: LS-DYNA's ``*CONTROL_DISCRETE_ELEMENT`` linear law
  (:class:`wdem.ContactModel`).
- :mod:`wdem.interactions.mechanics`: the normal spring-dashpot, tangential spring with
  history and Coulomb cap, and rolling resistance that laws share.
- :mod:`wdem.interactions.tables`: per-part and per-pair laws (``*DEFINE_DE_BY_PART``).
- :mod:`wdem.interactions.capillary`: liquid bridges (CAP = 1), an add-on force.
"""
