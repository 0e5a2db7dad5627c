"""Per-part and per-pair contact laws (``*DEFINE_DE_BY_PART``; LIGGGHTS' per-type-pair
coefficients): which law acts between two spheres, as the kernels look it up.

A part is a :class:`wdem.Material`: ``Scene.add_spheres(..., contact=law)`` gives the
material's spheres their own law, ``Scene.set_pair_contact(a, b, law)`` overrides one pair
of materials, and the scene's ``contact`` acts wherever neither is given. A pair of two
different parts without an override takes :func:`wdem.interactions.law.mixed` (the
arithmetic mean of each parameter). Spheres against planes use their own part's law.

When every pair has the same law the kernels read one parameter struct (no per-sphere part
index and no table: a scene of one part pays nothing); otherwise each sphere carries its
part and a contact reads ``table[part_i * P + part_j]``, a P x P table of parameter structs.
"""

from __future__ import annotations

from dataclasses import dataclass

from .law import ContactLaw, LawKey, check_compatible, mixed

__all__ = ["ContactTable"]


@dataclass(frozen=True)
class ContactTable:
    """The laws of a scene, resolved at build (frozen: later changes to the scene do not leak in).

    Attributes:
        default: the scene's law.
        parts: the law of each part (material index), in ``Scene.materials`` order.
        pairs: the law of every ordered pair ``(a, b)`` of parts, ``pairs[a][b]``.
        key: the compiled options shared by all of them.
    """

    default: ContactLaw
    parts: tuple
    pairs: tuple
    key: LawKey

    @classmethod
    def from_scene(cls, scene) -> "ContactTable":
        default = scene.contact
        n_parts = max(1, len(scene.materials))
        parts = tuple(scene.part_contacts.get(m, default) for m in range(n_parts))
        rows = []
        for a in range(n_parts):
            row = []
            for b in range(n_parts):
                law = scene.pair_contacts.get((min(a, b), max(a, b)))
                row.append(law if law is not None else mixed(parts[a], parts[b]))
            rows.append(tuple(row))
        laws = [default, *parts, *[law for row in rows for law in row]]
        check_compatible(laws, "Scene")
        # one key for all: flags widened to any part's needs (a part without rolling has FRICR 0)
        rolling = any(law.has_rolling for law in laws)
        epsd = any(law.epsd for law in laws)
        cap = any(law.capillary for law in laws)
        key = default.key(rolling=rolling, epsd=epsd, cap=cap)
        return cls(default, parts, tuple(rows), key)

    @property
    def laws(self) -> list:
        """Every distinct law in use."""
        out = []
        for law in [self.default, *self.parts, *[x for row in self.pairs for x in row]]:
            if law not in out:
                out.append(law)
        return out

    @property
    def uniform(self) -> bool:
        """One law for every pair (the kernels then need no table)."""
        first = self.pairs[0][0]
        return all(x == first for row in self.pairs for x in row) and all(p == first for p in self.parts)

    @property
    def n_parts(self) -> int:
        return len(self.parts)

    @property
    def rotational(self) -> bool:
        return any(law.rotational for law in self.laws)

    @property
    def capillary(self) -> bool:
        return self.key.cap

    def uniform_law(self) -> ContactLaw:
        """The law of a uniform table (the one every pair uses)."""
        return self.pairs[0][0] if self.uniform else self.default

    def table_params(self, F) -> list:
        """The P x P parameter structs, row-major."""
        return [law.params(F) for row in self.pairs for law in row]

    def rupture_distance(self, r1: float, r2: float) -> float:
        """Largest rupture gap of the capillary laws [length] (0 without capillarity)."""
        return max([law.rupture_distance(r1, r2) for law in self.laws if law.capillary], default=0.0)
