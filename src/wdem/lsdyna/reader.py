"""From a keyword deck to a :class:`wdem.Scene`: :func:`read_deck`.

Which keyword and field maps to which call is tabulated in ``docs/coming_from_lsdyna.md``
(section "Keyword decks"). The rules that are wdem's reading where the LS-DYNA manual leaves a
choice:

- The spheres keep the order of their ``*ELEMENT_DISCRETE_SPHERE`` cards; the parts' materials
  are registered in ascending part id. A blank or zero MASS (INERTIA) takes eq. 1 of the paper.
- A wall is made for every shell part named as MASTER of a ``*DEFINE_DE_TO_SURFACE_COUPLING``
  or ``*CONTACT_AUTOMATIC_NODES_TO_SURFACE`` (one wall per part, in the order of those
  keywords); its vertices are the part's nodes in ascending node id. SLAVE = 0 means all
  spheres (injected ones too).
- ``*LOAD_BODY_Z`` (X, Y) with a constant curve gives gravity ``-SF * value`` along that axis
  (LS-DYNA's body load is the base acceleration). Without a body load there is no gravity.
- ``*RIGIDWALL_PLANAR`` makes an analytic plane (``Scene.add_plane``) touched with the
  particle law, the wall as a sphere of infinite radius (its FRIC must be blank).
- ``*CONTROL_TIMESTEP``: DTINIT > 0 fixes wdem's (constant) step, TSSFAC > 0 is its
  ``dt_safety`` (blank: wdem's 0.2 of the critical estimate).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .keywords import LAYOUTS, NEVER
from .parser import Block, DeckError, Field, read_fields, tokenize

__all__ = ["Deck", "Skipped", "read_deck"]

_ALIASES = {"MAT_001": "MAT_ELASTIC", "MAT_020": "MAT_RIGID", "MAT_ELASTIC_001": "MAT_ELASTIC",
            "MAT_RIGID_020": "MAT_RIGID", "SECTION_SOLID_TITLE": "SECTION_SOLID_TITLE"}
_LAW_FIELDS = ("ndamp", "tdamp", "fric", "fricr", "normk", "sheark", "cap", "mxnsc", "gamma", "capvol", "capang",
               "clamp_normal", "rolling", "rolling_damping")
_LAW_OPTIONS = ("clamp_normal", "rolling", "rolling_damping")


@dataclass(frozen=True)
class Skipped:
    """A keyword read_deck did not use: its name, file and 1-based line."""

    keyword: str
    file: str
    line: int

    def __str__(self) -> str:
        return f"*{self.keyword} ({self.file}:{self.line})"


@dataclass
class Deck:
    """A keyword deck read into wdem.

    Attributes:
        scene: the :class:`wdem.Scene`.
        build_options: keyword arguments for :meth:`wdem.Scene.build` (``dt``, ``dt_safety``,
            ``precision``, ...; not ``device``).
        end_time: ``*CONTROL_TERMINATION`` ENDTIM [time], or None.
        output_interval: ``*DATABASE_BINARY_D3PLOT`` DT [time] (or ENDTIM / NPLTC), or None.
        skipped: the keywords not used (unknown to wdem), with file and line.
        title: ``*TITLE``.
        path: the deck's file.
        global_damping: ``*DAMPING_GLOBAL`` VALDMP [1/time], applied by :meth:`build`.
    """

    scene: object
    build_options: dict
    end_time: float | None
    output_interval: float | None
    skipped: list
    title: str = ""
    path: Path | None = None
    global_damping: float | None = None

    def build(self, device: str = "cpu", **overrides):
        """``scene.build(device=device, **build_options, **overrides)``, with ``*DAMPING_GLOBAL``
        VALDMP set as ``sim.bonds.global_damping`` [1/time] (mass-proportional damping of the
        bonded spheres)."""
        sim = self.scene.build(device=device, **{**self.build_options, **overrides})
        if self.global_damping:
            sim.bonds.global_damping = self.global_damping
        return sim


def read_deck(path) -> Deck:
    """Read an LS-DYNA keyword deck (``.k``, ``.key``, ``.dyn``) into a :class:`Deck`.

    Formats: fixed width (standard and long), free (commas), ``*INCLUDE``, ``*PARAMETER``; see
    :mod:`wdem.lsdyna.parser`. Unknown keywords are skipped with one warning that lists them
    (file and line); they are also in ``Deck.skipped``.

    Raises:
        DeckError: the deck cannot be read as given: the message names the file, the line, the
            keyword and the field, and what to change.
    """
    return _Reader(Path(path)).run()


@dataclass
class _Entity:
    block: Block
    card: int
    data: dict = field(default_factory=dict)


class _Reader:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.tokens = tokenize(path)
        self.params = self.tokens.params
        self.skipped: list[Skipped] = []
        self.node_chunks: list = []  # (ids, xyz, tc, rc, block, cards)
        self.sphere_chunks: list = []  # (fields, volume, block, cards)
        self.shell_chunks: list = []
        self.beam_chunks: list = []
        self.parts: dict[int, _Entity] = {}
        self.sections: dict[int, _Entity] = {}
        self.mats: dict[int, _Entity] = {}
        self.curves: dict[int, _Entity] = {}
        self.vectors: dict[int, _Entity] = {}
        self.boxes: dict[int, _Entity] = {}
        self.sets: dict[tuple[str, int], _Entity] = {}
        self.control_de: _Entity | None = None
        self.by_part: list[_Entity] = []
        self.pair: list[_Entity] = []
        self.couplings: list[tuple[str, _Entity]] = []
        self.injections: list[_Entity] = []
        self.active: _Entity | None = None
        self.bonds: list[tuple[str, _Entity]] = []
        self.loads: list[tuple[int, _Entity]] = []
        self.motions: list[_Entity] = []
        self.spc: list[tuple[str, _Entity]] = []
        self.velocities: list[tuple[str, _Entity]] = []
        self.planes: list[_Entity] = []
        self.termination: _Entity | None = None
        self.timestep: _Entity | None = None
        self.d3plot: _Entity | None = None
        self.build_block: _Entity | None = None
        self.damping: float | None = None

    # ------------------------------------------------------------------ cards
    def fields(self, blk: Block, cards, layout: list[Field]) -> dict:
        vals = read_fields(blk, cards, layout, self.params)
        for f in layout:
            if f.policy != "default":
                continue
            v = vals[f.name]
            bad = np.flatnonzero(np.asarray([x is not None and x != f.default for x in v]) if v.dtype == object
                                 else v != f.default)
            if bad.size:
                card = int(np.asarray(cards).reshape(-1)[bad[0]])
                val = v[bad[0]].item() if isinstance(v[bad[0]], np.generic) else v[bad[0]]
                raise blk.error(f"field {f.name} = {val!r}: wdem cannot honour a value other than the default "
                                f"({f.default!r}); remove it or set it to {f.default!r}", card)
        return vals

    def card(self, blk: Block, k: int, layout: list[Field], required: bool = True) -> dict | None:
        if k >= len(blk):
            if required:
                raise blk.error(f"missing card {k + 1} ({', '.join(f.name for f in layout)})", k)
            return {f.name: f.default for f in layout}
        vals = self.fields(blk, [k], layout)
        return {name: (v[0].item() if isinstance(v[0], np.generic) else v[0]) for name, v in vals.items()}

    def at(self, blk: Block, card: int | None = None):
        return _At(blk, card)

    def define(self, table: dict, key, ent: _Entity, what: str) -> None:
        if key in table:
            old = table[key]
            raise ent.block.error(f"duplicate id: {what} {key} is defined at {old.block.file}:"
                                  f"{old.block.line_of(old.card)} and again here", ent.card)
        table[key] = ent

    # ------------------------------------------------------------------ pass 1
    def run(self) -> Deck:
        for blk in self.tokens.blocks:
            self.dispatch(blk)
        if self.skipped:
            warnings.warn("read_deck: skipped keyword(s) wdem does not read: " + ", ".join(map(str, self.skipped)),
                          stacklevel=3)
        return self.assemble()

    def dispatch(self, blk: Block) -> None:
        kw = _ALIASES.get(blk.keyword, blk.keyword)
        title = ""
        start = 0
        if kw.startswith("WDEM_"):
            handler = getattr(self, "kw_" + kw.lower(), None)
            if handler is None:
                raise blk.error("unknown wdem extension keyword (known: *WDEM_OPTIONS, *WDEM_BUILD, "
                                "*WDEM_PAIR_CONTACT)")
            handler(blk)
            return
        if kw.endswith("_TITLE") and kw != "TITLE":
            kw = kw[: -len("_TITLE")]
            title = blk.text(0).strip() if len(blk) else ""
            start = 1
        elif kw.startswith("CONTACT_") and kw.endswith("_ID"):
            kw = kw[: -len("_ID")]
            start = 1
            self.card(blk, 0, LAYOUTS["CONTACT_ID"])
        name = kw
        if kw in ("LOAD_BODY_X", "LOAD_BODY_Y", "LOAD_BODY_Z"):
            name = "LOAD_BODY"
        elif kw in ("ELEMENT_DISCRETE_SPHERE_VOLUME",):
            name = "ELEMENT_DISCRETE_SPHERE"
        elif kw in ("SET_NODE_LIST", "SET_PART_LIST", "SET_SHELL_LIST", "SET_NODE_LIST_GENERATE"):
            name = "SET"
        handler = getattr(self, "kw_" + name.lower(), None)
        if handler is None:
            self.skipped.append(Skipped(blk.keyword, blk.file, blk.line))
            return
        if blk.options and name not in _OPTION_KEYS:
            raise blk.error(f"*WDEM_OPTIONS given for *{blk.keyword}, which takes none")
        handler(blk, kw, start, title)

    # ----- particles and parts
    def kw_node(self, blk, kw, start, title):
        cards = np.arange(start, len(blk))
        v = self.fields(blk, cards, LAYOUTS["NODE"][0])
        self.node_chunks.append((v["NID"], np.stack([v["X"], v["Y"], v["Z"]], axis=1), v["TC"], v["RC"], blk, cards))

    def kw_element_discrete_sphere(self, blk, kw, start, title):
        cards = np.arange(start, len(blk))
        v = self.fields(blk, cards, LAYOUTS["ELEMENT_DISCRETE_SPHERE"][0])
        self.sphere_chunks.append((v, kw.endswith("_VOLUME"), blk, cards))

    def kw_element_shell(self, blk, kw, start, title):
        cards = np.arange(start, len(blk))
        self.shell_chunks.append((self.fields(blk, cards, LAYOUTS["ELEMENT_SHELL"][0]), blk, cards))

    def kw_element_beam(self, blk, kw, start, title):
        cards = np.arange(start, len(blk))
        v = self.fields(blk, cards, LAYOUTS["ELEMENT_BEAM"][0])
        v["TS1"] = np.zeros(len(cards))
        self.beam_chunks.append((v, blk, cards))

    def kw_element_beam_thickness(self, blk, kw, start, title):
        cards = np.arange(start, len(blk))
        if len(cards) % 2:
            raise blk.error("missing card: each beam takes two cards (the element and its thickness)", len(blk))
        v = self.fields(blk, cards[0::2], LAYOUTS["ELEMENT_BEAM"][0])
        t = self.fields(blk, cards[1::2], LAYOUTS["ELEMENT_BEAM_THICKNESS"][0])
        _same_or_blank(blk, cards[1::2], t["TS1"], t["TS2"], "TS2", "TS1 (capsule beams are round)")
        v["TS1"] = t["TS1"]
        self.beam_chunks.append((v, blk, cards[0::2]))

    def kw_part(self, blk, kw, start, title):
        k = start
        while k < len(blk):
            heading = blk.text(k).strip()
            c = self.card(blk, k + 1, LAYOUTS["PART"][1])
            self.define(self.parts, c["PID"], _Entity(blk, k + 1, {**c, "heading": heading}), "part")
            k += 2

    def _section(self, blk, start, title, kind, layout, ncards):
        k = start
        while k < len(blk):
            data = {"kind": kind, "title": title}
            for j in range(ncards):
                c = self.card(blk, k + j, layout[j], required=(j == 0) or kind != "solid")
                data.update(c or {})
            self.define(self.sections, data["SECID"], _Entity(blk, k, data), "section")
            k += ncards

    def kw_section_solid(self, blk, kw, start, title):
        self._section(blk, start, title, "solid", LAYOUTS["SECTION_SOLID"], 1)

    def kw_section_shell(self, blk, kw, start, title):
        self._section(blk, start, title, "shell", LAYOUTS["SECTION_SHELL"], 2)

    def kw_section_beam(self, blk, kw, start, title):
        self._section(blk, start, title, "beam", LAYOUTS["SECTION_BEAM"], 2)

    def kw_mat_elastic(self, blk, kw, start, title):
        c = self.card(blk, start, LAYOUTS["MAT_ELASTIC"][0])
        self.define(self.mats, c["MID"], _Entity(blk, start, {**c, "kind": "elastic", "title": title}), "material")

    def kw_mat_rigid(self, blk, kw, start, title):
        lay = LAYOUTS["MAT_RIGID"]
        c = self.card(blk, start, lay[0])
        for j in (1, 2):
            self.card(blk, start + j, lay[j], required=False)
        self.define(self.mats, c["MID"], _Entity(blk, start, {**c, "kind": "rigid", "title": title}), "material")

    # ----- DEM
    def kw_control_discrete_element(self, blk, kw, start, title):
        if self.control_de is not None:
            raise blk.error(f"given twice (first at {self.control_de.block.file}:{self.control_de.block.line})")
        c1 = self.card(blk, start, LAYOUTS["CONTROL_DISCRETE_ELEMENT"][0])
        c2 = self.card(blk, start + 1, LAYOUTS["CONTROL_DISCRETE_ELEMENT"][1], required=False) or {}
        self.control_de = _Entity(blk, start, {**c1, **c2})

    def kw_define_de_by_part(self, blk, kw, start, title):
        lay = LAYOUTS["DEFINE_DE_BY_PART"]
        c1 = self.card(blk, start, lay[0])
        c2 = self.card(blk, start + 1, lay[1], required=False) or {}
        self.by_part.append(_Entity(blk, start, {**c1, **c2}))

    def kw_define_de_to_surface_coupling(self, blk, kw, start, title):
        lay = LAYOUTS["DEFINE_DE_TO_SURFACE_COUPLING"]
        c = {**self.card(blk, start, lay[0]), **self.card(blk, start + 1, lay[1])}
        self.couplings.append(("surface", _Entity(blk, start, c)))

    def kw_define_de_to_beam_coupling(self, blk, kw, start, title):
        lay = LAYOUTS["DEFINE_DE_TO_BEAM_COUPLING"]
        c = {**self.card(blk, start, lay[0]), **self.card(blk, start + 1, lay[1])}
        self.couplings.append(("beam", _Entity(blk, start, c)))

    def kw_contact_automatic_nodes_to_surface(self, blk, kw, start, title):
        lay = LAYOUTS["CONTACT_AUTOMATIC_NODES_TO_SURFACE"]
        c = {**self.card(blk, start, lay[0]), **(self.card(blk, start + 1, lay[1], required=False) or {})}
        c3 = self.card(blk, start + 2, lay[2], required=False) or {"SFS": 1.0, "SFM": 1.0}
        for name in ("SFM", "SFST", "SFMT", "FSF", "VSF"):
            if c3.get(name, 1.0) not in (0.0, 1.0):
                raise blk.error(f"field {name} = {c3[name]!r}: wdem cannot honour a value other than 1 (the "
                                "penalty scale of the sphere is SFS)", start + 2)
        c.update(c3)
        self.couplings.append(("nts", _Entity(blk, start, c)))

    def kw_contact_constraint_nodes_to_surface(self, blk, kw, start, title):
        lay = LAYOUTS["CONTACT_CONSTRAINT_NODES_TO_SURFACE"]
        c = dict(self.card(blk, start, lay[0]))
        for j in (1, 2):
            c.update(self.card(blk, start + j, lay[j], required=False) or {})
        self.couplings.append(("constraint", _Entity(blk, start, c)))

    def kw_define_de_injection(self, blk, kw, start, title):
        lay = LAYOUTS["DEFINE_DE_INJECTION"]
        self.injections.append(_Entity(blk, start, {**self.card(blk, start, lay[0]),
                                                    **self.card(blk, start + 1, lay[1])}))

    def kw_define_de_active_region(self, blk, kw, start, title):
        if self.active is not None:
            raise blk.error("wdem takes one active region per deck")
        self.active = _Entity(blk, start, self.card(blk, start, LAYOUTS["DEFINE_DE_ACTIVE_REGION"][0]))

    def kw_define_box(self, blk, kw, start, title):
        for k in range(start, len(blk)):
            c = self.card(blk, k, LAYOUTS["DEFINE_BOX"][0])
            self.define(self.boxes, c["BOXID"], _Entity(blk, k, c), "box")

    def kw_define_vector(self, blk, kw, start, title):
        for k in range(start, len(blk)):
            c = self.card(blk, k, LAYOUTS["DEFINE_VECTOR"][0])
            self.define(self.vectors, c["VID"], _Entity(blk, k, c), "vector")

    def kw_define_de_bond(self, blk, kw, start, title):
        lay = LAYOUTS["DEFINE_DE_BOND"]
        c1 = self.card(blk, start, lay[0])
        f2 = [Field(f.name, "f", None) for f in lay[1]]
        c2 = self.card(blk, start + 1, f2)
        c3 = self.card(blk, start + 2, lay[2], required=False) or {"PRECRK": 0, "CKTYPE": 0}
        self.bonds.append(("bond", _Entity(blk, start, {**c1, **c2, **c3})))

    def kw_define_de_hbond(self, blk, kw, start, title):
        lay = LAYOUTS["DEFINE_DE_HBOND"]
        c1 = self.card(blk, start, lay[0])
        c2 = self.card(blk, start + 1, lay[1])
        c3 = self.card(blk, start + 2, lay[2], required=False) or {"PRECRK": 0, "CKTYPE": 0}
        self.bonds.append(("hbond", _Entity(blk, start, {**c1, **c2, **c3})))

    # ----- curves, loads, motion, initial conditions
    def kw_define_curve(self, blk, kw, start, title):
        c = self.card(blk, start, LAYOUTS["DEFINE_CURVE"][0])
        pts = self.fields(blk, np.arange(start + 1, len(blk)), LAYOUTS["CURVE_POINT"][0])
        if len(pts["A"]) == 0:
            raise blk.error(f"curve {c['LCID']} has no points: missing card (A1, O1)", start + 1)
        sfa = c["SFA"] if c["SFA"] != 0.0 else 1.0
        sfo = c["SFO"] if c["SFO"] != 0.0 else 1.0
        a = pts["A"] if (sfa == 1.0 and c["OFFA"] == 0.0) else sfa * (pts["A"] + c["OFFA"])
        o = pts["O"] if (sfo == 1.0 and c["OFFO"] == 0.0) else sfo * (pts["O"] + c["OFFO"])
        if a.size > 1 and np.any(np.diff(a) <= 0.0):
            k = int(np.flatnonzero(np.diff(a) <= 0.0)[0]) + 1
            raise blk.error(f"curve {c['LCID']}: the abscissae must increase (point {k + 1})", start + 1 + k)
        self.define(self.curves, c["LCID"], _Entity(blk, start, {"t": a, "v": o, "title": title}), "curve")

    def kw_load_body(self, blk, kw, start, title):
        axis = "XYZ".index(kw[-1])
        self.loads.append((axis, _Entity(blk, start, self.card(blk, start, LAYOUTS["LOAD_BODY"][0]))))

    def kw_boundary_prescribed_motion_rigid(self, blk, kw, start, title):
        if start == len(blk):
            raise blk.error("missing card (PID, DOF, VAD, LCID, SF, VID, DEATH, BIRTH)")
        for k in range(start, len(blk)):
            self.motions.append(_Entity(blk, k, self.card(blk, k, LAYOUTS["BOUNDARY_PRESCRIBED_MOTION_RIGID"][0])))

    def kw_boundary_spc_node(self, blk, kw, start, title):
        for k in range(start, len(blk)):
            self.spc.append(("node", _Entity(blk, k, self.card(blk, k, LAYOUTS["BOUNDARY_SPC_NODE"][0]))))

    def kw_boundary_spc_set(self, blk, kw, start, title):
        for k in range(start, len(blk)):
            self.spc.append(("set", _Entity(blk, k, self.card(blk, k, LAYOUTS["BOUNDARY_SPC_SET"][0]))))

    def kw_initial_velocity(self, blk, kw, start, title):
        lay = LAYOUTS["INITIAL_VELOCITY"]
        self.velocities.append(("set", _Entity(blk, start, {**self.card(blk, start, lay[0]),
                                                            **self.card(blk, start + 1, lay[1])})))

    def kw_initial_velocity_node(self, blk, kw, start, title):
        cards = np.arange(start, len(blk))
        self.velocities.append(("node", _Entity(blk, start, {"v": self.fields(blk, cards, LAYOUTS[
            "INITIAL_VELOCITY_NODE"][0]), "cards": cards})))

    def kw_initial_velocity_generation(self, blk, kw, start, title):
        lay = LAYOUTS["INITIAL_VELOCITY_GENERATION"]
        self.velocities.append(("generation", _Entity(blk, start, {**self.card(blk, start, lay[0]),
                                                                   **self.card(blk, start + 1, lay[1])})))

    def kw_set(self, blk, kw, start, title):
        kind = {"SET_NODE_LIST": "node", "SET_NODE_LIST_GENERATE": "node", "SET_PART_LIST": "part",
                "SET_SHELL_LIST": "shell"}[kw]
        head = self.card(blk, start, LAYOUTS["SET_HEADER"][0])
        v = self.fields(blk, np.arange(start + 1, len(blk)), LAYOUTS["SET_LIST"][0])
        ids = np.stack([v[f"ID{k}"] for k in range(1, 9)], axis=1).reshape(-1) if len(blk) > start + 1 else \
            np.zeros(0, dtype=np.int64)
        if kw.endswith("_GENERATE"):
            pairs = ids.reshape(-1, 2)
            pairs = pairs[(pairs != 0).any(axis=1)]
            if np.any(pairs[:, 1] < pairs[:, 0]):
                raise blk.error("a range B_END < B_BEG", start + 1)
            ids = np.concatenate([np.arange(a, b + 1) for a, b in pairs]) if len(pairs) else ids[:0]
        else:
            ids = ids[ids != 0]
        self.define(self.sets, (kind, head["SID"]), _Entity(blk, start, {"ids": ids.astype(np.int64)}),
                    f"{kind} set")

    def kw_rigidwall_planar(self, blk, kw, start, title):
        lay = LAYOUTS["RIGIDWALL_PLANAR"]
        c = {**self.card(blk, start, lay[0]), **self.card(blk, start + 1, lay[1])}
        if c["DEATH"] != 0.0 and c["DEATH"] < NEVER:
            raise blk.error(f"field DEATH = {c['DEATH']!r}: wdem's planes are never removed; leave it blank", start)
        self.planes.append(_Entity(blk, start, c))

    def kw_control_termination(self, blk, kw, start, title):
        self.termination = _Entity(blk, start, self.card(blk, start, LAYOUTS["CONTROL_TERMINATION"][0]))

    def kw_control_timestep(self, blk, kw, start, title):
        self.timestep = _Entity(blk, start, self.card(blk, start, LAYOUTS["CONTROL_TIMESTEP"][0]))

    def kw_damping_global(self, blk, kw, start, title):
        c = self.card(blk, start, LAYOUTS["DAMPING_GLOBAL"][0])
        if c["LCID"] != 0:
            raise blk.error(f"field LCID = {c['LCID']}: wdem's global damping is a constant VALDMP; leave LCID blank",
                            start)
        for name in ("STX", "STY", "STZ", "SRX", "SRY", "SRZ"):
            if c[name] not in (0.0, 1.0):
                raise blk.error(f"field {name} = {c[name]!r}: wdem damps all directions alike (1 or blank)", start)
        if c["VALDMP"] < 0.0:
            raise blk.error(f"field VALDMP = {c['VALDMP']!r} must be >= 0 [1/time]", start)
        self.damping = float(c["VALDMP"])

    def kw_database_binary_d3plot(self, blk, kw, start, title):
        self.d3plot = _Entity(blk, start, self.card(blk, start, LAYOUTS["DATABASE_BINARY_D3PLOT"][0]))

    # ----- wdem extensions (written as $WDEM> comment cards)
    def _options(self, blk) -> dict:
        from .parser import parse_options

        out = {}
        for k in range(len(blk)):
            for key, val in parse_options(blk.text(k), blk, k).items():
                if key in out:
                    raise blk.error(f"option {key} given twice", k)
                out[key] = val
        return out

    def kw_wdem_build(self, blk):
        self.build_block = _Entity(blk, 0, self._options(blk))

    def kw_wdem_pair_contact(self, blk):
        self.pair.append(_Entity(blk, 0, self._options(blk)))

    # ------------------------------------------------------------------ pass 2
    def assemble(self) -> Deck:
        import wdem

        self.wdem = wdem
        self._nodes()
        contact = self._contact()
        gravity = self._gravity()
        with self.at(self.control_de.block if self.control_de else self.tokens.blocks[0] if self.tokens.blocks
                     else None):
            scene = wdem.Scene(gravity=gravity, contact=contact)
        self.scene = scene
        self._materials()
        self._part_laws()
        self._spheres()
        self._planes()
        self._walls()
        self._injections()
        self._active_region()
        self._bonds()
        self._pairs()
        build = self._build_options()
        end = None
        if self.termination is not None and self.termination.data["ENDTIM"] > 0.0:
            end = float(self.termination.data["ENDTIM"])
        interval = None
        if self.d3plot is not None:
            d = self.d3plot.data
            if d["DT"] > 0.0:
                interval = float(d["DT"])
            elif d["NPLTC"] > 0:
                if end is None:
                    raise self.d3plot.block.error("NPLTC needs *CONTROL_TERMINATION ENDTIM")
                interval = end / d["NPLTC"]
        if self.damping and not scene.bonds:
            raise DeckError("*DAMPING_GLOBAL: wdem's global damping acts on bonded spheres (*DEFINE_DE_BOND); the "
                            "deck has no bonds", self.path)
        return Deck(scene, build, end, interval, self.skipped, self.tokens.title, self.path, self.damping)

    # ----- nodes
    def _nodes(self) -> None:
        if self.node_chunks:
            self.nid = np.concatenate([c[0] for c in self.node_chunks])
            self.xyz = np.concatenate([c[1] for c in self.node_chunks])
            self.tc = np.concatenate([c[2] for c in self.node_chunks])
            self.rc = np.concatenate([c[3] for c in self.node_chunks])
        else:
            self.nid = np.zeros(0, dtype=np.int64)
            self.xyz = np.zeros((0, 3))
            self.tc = self.rc = np.zeros(0, dtype=np.int64)
        self.order = np.argsort(self.nid, kind="stable")
        self.sorted_nid = self.nid[self.order]
        dup = np.flatnonzero(np.diff(self.sorted_nid) == 0)
        if dup.size:
            j = int(self.order[dup[0] + 1])
            blk, card = self._node_origin(j)
            raise blk.error(f"duplicate id: node {int(self.nid[j])} is defined twice", card)

    def _node_origin(self, j: int):
        for ids, _, _, _, blk, cards in self.node_chunks:
            if j < len(ids):
                return blk, int(cards[j])
            j -= len(ids)
        raise IndexError(j)

    def node_index(self, ids: np.ndarray, blk: Block, cards, what: str) -> np.ndarray:
        """Indices into the node arrays of node ids ``ids``; a DeckError names the first missing one."""
        ids = np.asarray(ids, dtype=np.int64)
        pos = np.searchsorted(self.sorted_nid, ids)
        pos = np.minimum(pos, max(len(self.sorted_nid) - 1, 0))
        ok = (self.sorted_nid[pos] == ids) if len(self.sorted_nid) else np.zeros(len(ids), dtype=bool)
        if not ok.all():
            k = int(np.flatnonzero(~ok)[0])
            card = int(np.asarray(cards).reshape(-1)[min(k, len(np.asarray(cards).reshape(-1)) - 1)])
            raise blk.error(f"{what} refers to node {int(ids[k])}, which no *NODE defines", card)
        return self.order[pos]

    # ----- contact laws
    def _contact(self):
        wdem = self.wdem
        if self.control_de is None:
            with self.at(None):
                return wdem.ContactModel()
        d, blk = self.control_de.data, self.control_de.block
        kw = dict(ndamp=d["NDAMP"], tdamp=d["TDAMP"], fric=d["FRIC"], fricr=d["FRICR"],
                  normk=d["NORMK"] if d["NORMK"] != 0.0 else 0.01, sheark=d["SHEARK"] if d["SHEARK"] != 0.0 else 2 / 7,
                  cap=d["CAP"], mxnsc=d["MXNSC"], gamma=d["GAMMA"], capvol=d["CAPVOL"], capang=d["CAPANG"])
        kw.update(_law_options(blk, blk.options))
        with self.at(blk, self.control_de.card):
            return wdem.ContactModel(**kw)

    def _gravity(self):
        g = [0.0, 0.0, 0.0]
        seen = {}
        for axis, ent in self.loads:
            d, blk = ent.data, ent.block
            if axis in seen:
                raise blk.error(f"a second *LOAD_BODY_{'XYZ'[axis]} (the first at line {seen[axis]})", ent.card)
            seen[axis] = blk.line
            if d["LCID"] == 0:
                raise blk.error("field LCID = 0: a body load needs a curve (*DEFINE_CURVE) of its acceleration",
                                ent.card)
            c = self.curve(d["LCID"], blk, ent.card, "LCID")
            if np.any(c.values != c.values[0]):
                raise blk.error(f"curve {d['LCID']} varies in time: wdem's gravity is constant; give a constant "
                                "curve", ent.card)
            g[axis] = -(d["SF"] * float(c.values[0, 0]))
        return tuple(g)

    def curve(self, lcid: int, blk: Block, card: int, name: str):
        if lcid not in self.curves:
            raise blk.error(f"field {name} = {lcid}: curve {lcid} is not defined (*DEFINE_CURVE)", card)
        ent = self.curves[lcid]
        with self.at(ent.block, ent.card):
            return self.wdem.Curve(ent.data["t"], ent.data["v"])

    def curve_or_constant(self, lcid: int, sf: float, blk, card, name):
        """A scalar curve (scaled by ``sf``) or, for a one-point curve, its constant value."""
        c = self.curve(lcid, blk, card, name)
        if c.times.size == 1:
            return sf * float(c.values[0, 0]) if sf != 1.0 else float(c.values[0, 0])
        if sf == 1.0:
            return c
        return self.wdem.Curve(c.times, c.values[:, 0] * sf)

    # ----- materials and parts
    def part(self, pid: int, blk: Block, card: int, name: str = "PID") -> _Entity:
        if pid not in self.parts:
            raise blk.error(f"field {name} = {pid}: part {pid} is not defined (*PART)", card)
        return self.parts[pid]

    def _materials(self) -> None:
        self.part_material: dict[int, object] = {}
        for pid in sorted(self.parts):
            ent = self.parts[pid]
            d = ent.data
            if d["SECID"] not in self.sections:
                raise ent.block.error(f"part {pid}: field SECID = {d['SECID']}: section {d['SECID']} is not defined",
                                      ent.card)
            if d["MID"] not in self.mats:
                raise ent.block.error(f"part {pid}: field MID = {d['MID']}: material {d['MID']} is not defined",
                                      ent.card)
            mat = self.mats[d["MID"]]
            if mat.data["kind"] != "elastic":
                continue
            if self.sections[d["SECID"]].data["kind"] != "solid":
                continue
            m = mat.data
            with self.at(mat.block, mat.card):
                material = self.wdem.Material(density=m["RO"], youngs_modulus=m["E"], poisson_ratio=m["PR"],
                                              name=d["heading"])
            sec = self.sections[d["SECID"]].data
            if sec["ELFORM"] not in (0, 1):
                s = self.sections[d["SECID"]]
                raise s.block.error(f"field ELFORM = {sec['ELFORM']}: a discrete-sphere part takes a blank section "
                                    "(ELFORM 0 or 1, paper 2.1)", s.card)
            self.part_material[pid] = material
            self.scene.material_index(material)

    def dem_material(self, pid: int, blk, card, name="PID"):
        ent = self.part(pid, blk, card, name)
        if pid not in self.part_material:
            raise blk.error(f"field {name} = {pid}: part {pid} is not a discrete-element part (it needs "
                            "*MAT_ELASTIC and *SECTION_SOLID)", card)
        return self.part_material[pid]

    def _part_laws(self) -> None:
        from ..interactions.law import check_compatible

        self.part_law: dict[int, object] = {}
        for ent in self.by_part:
            d, blk = ent.data, ent.block
            mat = self.dem_material(d["PID"], blk, ent.card)
            kw = {}
            for key, name in (("ndamp", "NDAMP"), ("tdamp", "TDAMP"), ("fric", "FRICS"), ("fricr", "FRICR"),
                              ("normk", "NORMK"), ("sheark", "SHEARK"), ("gamma", "GAMMA"), ("capvol", "VOL"),
                              ("capang", "ANG")):
                if d[name] is not None and not (key in ("normk", "sheark") and d[name] == 0.0):
                    kw[key] = d[name]
            kw.update(_law_options(blk, blk.options))
            with self.at(blk, ent.card):
                law = dataclasses.replace(self.scene.contact, **kw)
                check_compatible([self.scene.contact, law], "*DEFINE_DE_BY_PART")
            mi = self.scene.material_index(mat)
            if mi in self.part_law and self.part_law[mi] != law:
                raise blk.error(f"part {d['PID']} has the same material as another part with a different law: give "
                                "the parts different *PART headings (material names)", ent.card)
            self.part_law[mi] = law

    # ----- spheres
    def _spheres(self) -> None:
        if not self.sphere_chunks:
            self.sphere_node = np.zeros(0, dtype=np.int64)
            self.node_sphere = np.full(len(self.nid), -1, dtype=np.int64)
            return
        v = {k: np.concatenate([c[0][k] for c in self.sphere_chunks]) for k in ("NID", "PID", "MASS", "INERTIA",
                                                                                   "RADIUS")}
        vol = np.concatenate([np.full(len(c[0]["NID"]), c[1]) for c in self.sphere_chunks])
        origin = [(c[2], c[3]) for c in self.sphere_chunks]
        counts = np.cumsum([len(c[0]["NID"]) for c in self.sphere_chunks])

        def where(j):
            b = int(np.searchsorted(counts, j, side="right"))
            blk, cards = origin[b]
            return blk, int(cards[j - (counts[b - 1] if b else 0)])

        idx = np.empty(len(v["NID"]), dtype=np.int64)
        for b, (blk, cards) in enumerate(origin):
            lo = counts[b - 1] if b else 0
            idx[lo:counts[b]] = self.node_index(v["NID"][lo:counts[b]], blk, cards, "the sphere")
        node_sphere = np.full(len(self.nid), -1, dtype=np.int64)
        dup = np.flatnonzero(np.bincount(idx, minlength=len(self.nid)) > 1)
        if dup.size:
            j = int(np.flatnonzero(idx == dup[0])[1])
            blk, card = where(j)
            raise blk.error(f"duplicate id: node {int(v['NID'][j])} carries two spheres", card)
        node_sphere[idx] = np.arange(len(idx))
        self.node_sphere, self.sphere_node = node_sphere, idx
        bad = np.flatnonzero(v["RADIUS"] <= 0.0)
        if bad.size:
            blk, card = where(int(bad[0]))
            raise blk.error(f"field RADIUS = {v['RADIUS'][bad[0]]!r}: radii must be > 0", card)
        tc, rc = self.tc[idx], self.rc[idx]
        bad = np.flatnonzero(((tc != 0) & (tc != 7)) | ((rc != 0) & (rc != 7)))
        if bad.size:
            j = int(idx[bad[0]])
            blk, card = self._node_origin(j)
            raise blk.error(f"field TC/RC = {int(self.tc[j])}/{int(self.rc[j])}: wdem fixes a sphere completely "
                            "(TC = 7) or not at all", card)
        n = len(idx)
        fixed = tc == 7
        vel = np.zeros((n, 3))
        ang = np.zeros((n, 3))
        self._spc(fixed)
        self._initial_velocities(vel, ang)
        pid = v["PID"]
        # runs of consecutive spheres of one part and form
        cut = np.flatnonzero((np.diff(pid) != 0) | (np.diff(vol.astype(np.int8)) != 0)) + 1
        bounds = np.concatenate([[0], cut, [n]])
        pos = self.xyz[idx]
        for a, b in zip(bounds[:-1], bounds[1:]):
            blk, card = where(int(a))
            mat = self.dem_material(int(pid[a]), blk, card)
            mi = self.scene.material_index(mat)
            mass, inertia, r = v["MASS"][a:b], v["INERTIA"][a:b], v["RADIUS"][a:b]
            bad = np.flatnonzero((mass < 0.0) | (inertia < 0.0))
            if bad.size:
                blk, card = where(int(a + bad[0]))
                raise blk.error("fields MASS and INERTIA must be >= 0 (0: from the radius and density, eq. 1)", card)
            m_arg = None
            if np.any(mass != 0.0) or vol[a]:
                rho = 1.0 if vol[a] else mat.density
                m_arg = np.where(mass != 0.0, mass, 4.0 / 3.0 * math.pi * r**3 * rho)
            i_arg = None
            if np.any(inertia != 0.0):
                mm = m_arg if m_arg is not None else 4.0 / 3.0 * math.pi * r**3 * mat.density
                i_arg = np.where(inertia != 0.0, inertia, 0.4 * mm * r**2)
            with self.at(blk, card):
                self.scene.add_spheres(pos[a:b], r, mat, velocities=vel[a:b], angular_velocities=ang[a:b],
                                       fixed=fixed[a:b], mass=m_arg, inertia=i_arg, volume_form=bool(vol[a]),
                                       contact=self.part_law.get(mi))
        for mi, law in self.part_law.items():
            self.scene.part_contacts.setdefault(mi, law)

    def node_set(self, sid: int, blk, card, name: str) -> np.ndarray:
        key = ("node", sid)
        if key not in self.sets:
            raise blk.error(f"field {name} = {sid}: node set {sid} is not defined (*SET_NODE_LIST)", card)
        ent = self.sets[key]
        return self.node_index(ent.data["ids"], ent.block, [ent.card + 1], "the node set")

    def part_set(self, sid: int, blk, card, name: str) -> list[int]:
        key = ("part", sid)
        if key not in self.sets:
            raise blk.error(f"field {name} = {sid}: part set {sid} is not defined (*SET_PART_LIST)", card)
        ids = [int(p) for p in self.sets[key].data["ids"]]
        for p in ids:
            if p not in self.parts:
                ent = self.sets[key]
                raise ent.block.error(f"the part set refers to part {p}, which no *PART defines", ent.card)
        return ids

    def spheres_of_nodes(self, nodes: np.ndarray, blk, card, what: str) -> np.ndarray:
        s = self.node_sphere[nodes]
        if np.any(s < 0):
            k = int(np.flatnonzero(s < 0)[0])
            raise blk.error(f"{what}: node {int(self.nid[nodes[k]])} carries no sphere "
                            "(*ELEMENT_DISCRETE_SPHERE)", card)
        return s

    def _spc(self, fixed: np.ndarray) -> None:
        rotational = self.scene.rotational
        for kind, ent in self.spc:
            d, blk = ent.data, ent.block
            if kind == "node":
                nodes = self.node_index([d["NID"]], blk, [ent.card], "*BOUNDARY_SPC_NODE")
            else:
                nodes = self.node_set(d["NSID"], blk, ent.card, "NSID")
            s = self.spheres_of_nodes(nodes, blk, ent.card, "*BOUNDARY_SPC")
            trans = (d["DOFX"], d["DOFY"], d["DOFZ"])
            rot = (d["DOFRX"], d["DOFRY"], d["DOFRZ"])
            if trans != (1, 1, 1) or (rotational and rot != (1, 1, 1)) or any(x not in (0, 1) for x in rot):
                raise blk.error(f"DOFX..DOFRZ = {trans + rot}: wdem fixes a sphere in all its degrees of freedom "
                                "(1, 1, 1, 1, 1, 1; rotations may be 0 in a frictionless, central-force model)",
                                ent.card)
            fixed[s] = True

    def _initial_velocities(self, vel: np.ndarray, ang: np.ndarray) -> None:
        n = len(vel)
        for kind, ent in self.velocities:
            d, blk = ent.data, ent.block
            if kind == "node":
                v = d["v"]
                nodes = self.node_index(v["NID"], blk, d["cards"], "*INITIAL_VELOCITY_NODE")
                s = self.spheres_of_nodes(nodes, blk, ent.card, "*INITIAL_VELOCITY_NODE")
                vel[s] = np.stack([v["VX"], v["VY"], v["VZ"]], axis=1)
                ang[s] = np.stack([v["VXR"], v["VYR"], v["VZR"]], axis=1)
            elif kind == "set":
                s = np.arange(n) if d["NSID"] == 0 else self.spheres_of_nodes(
                    self.node_set(d["NSID"], blk, ent.card, "NSID"), blk, ent.card, "*INITIAL_VELOCITY")
                vel[s] = (d["VX"], d["VY"], d["VZ"])
                ang[s] = (d["VXR"], d["VYR"], d["VZR"])
            else:
                styp = d["STYP"]
                if styp == 3:
                    s = self.spheres_of_nodes(self.node_set(d["ID"], blk, ent.card, "ID"), blk, ent.card,
                                              "*INITIAL_VELOCITY_GENERATION")
                elif styp in (1, 2):
                    pids = self.part_set(d["ID"], blk, ent.card, "ID") if styp == 1 else [d["ID"]]
                    pid_of = np.concatenate([c[0]["PID"] for c in self.sphere_chunks]) if self.sphere_chunks else \
                        np.zeros(0, dtype=np.int64)
                    for p in pids:
                        self.part(p, blk, ent.card, "ID")
                    s = np.flatnonzero(np.isin(pid_of, pids))
                else:
                    raise blk.error(f"field STYP = {styp}: wdem reads 1 (part set), 2 (part) or 3 (node set)",
                                    ent.card)
                axis = np.array([d["NX"], d["NY"], d["NZ"]], dtype=np.float64)
                w = np.zeros(3)
                if d["OMEGA"] != 0.0:
                    ln = float(np.linalg.norm(axis))
                    if ln == 0.0:
                        raise blk.error("OMEGA is given but the axis NX, NY, NZ is zero", ent.card + 1)
                    w = d["OMEGA"] * axis / ln
                x = self.xyz[self.sphere_node[s]] - np.array([d["XC"], d["YC"], d["ZC"]])
                vel[s] = np.array([d["VX"], d["VY"], d["VZ"]]) + np.cross(w, x)
                if self.scene.rotational:
                    ang[s] = w

    # ----- planes and walls
    def _planes(self) -> None:
        for ent in self.planes:
            d, blk = ent.data, ent.block
            p = np.array([d["XT"], d["YT"], d["ZT"]])
            nrm = np.array([d["XH"], d["YH"], d["ZH"]]) - p
            opts = _take(blk, blk.options, ("normal",))
            if "normal" in opts:
                nrm = np.asarray(opts["normal"], dtype=np.float64)
            with self.at(blk, ent.card + 1):
                self.scene.add_plane(point=p, normal=nrm)

    def shells_of(self, pids: list[int], blk, card, what: str):
        """Vertices (the parts' nodes, ascending id) and triangles of the shell parts ``pids``."""
        faces, owners = [], []
        for v, sblk, cards in self.shell_chunks:
            sel = np.flatnonzero(np.isin(v["PID"], pids))
            if sel.size:
                quad = np.stack([v["N1"][sel], v["N2"][sel], v["N3"][sel], v["N4"][sel]], axis=1)
                idx = self.node_index(quad[:, :3].reshape(-1), sblk, np.repeat(cards[sel], 3), "the shell")
                idx4 = np.where(quad[:, 3] != 0, 0, -1)
                has4 = (quad[:, 3] != 0) & (quad[:, 3] != quad[:, 2])
                n4 = np.full(len(sel), -1, dtype=np.int64)
                if has4.any():
                    n4[has4] = self.node_index(quad[has4, 3], sblk, cards[sel][has4], "the shell")
                del idx4
                tri = idx.reshape(-1, 3)
                faces.append(tri)
                if has4.any():
                    faces.append(np.stack([tri[has4, 0], tri[has4, 2], n4[has4]], axis=1))
                owners.append(sel)
        if not faces:
            raise blk.error(f"{what}: part(s) {pids} have no shell elements (*ELEMENT_SHELL)", card)
        f = np.concatenate(faces)
        used = np.unique(f)
        order = np.argsort(self.nid[used], kind="stable")
        used = used[order]
        remap = np.full(len(self.nid), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        return self.xyz[used], remap[f]

    def selection(self, sid: int, stype: int, kinds: dict, blk, card, name: str):
        """SLAVE / SSID selections: sphere ids, a tuple of materials, or None (all)."""
        if sid == 0:
            return None
        kind = kinds.get(stype)
        if kind == "nodeset":
            return self.spheres_of_nodes(self.node_set(sid, blk, card, name), blk, card, name)
        if kind == "node":
            return self.spheres_of_nodes(self.node_index([sid], blk, [card], name), blk, card, name)
        if kind == "partset":
            return tuple(self.dem_material(p, blk, card, name) for p in self.part_set(sid, blk, card, name))
        if kind == "part":
            return (self.dem_material(sid, blk, card, name),)
        raise blk.error(f"type {stype} of {name}: wdem reads {', '.join(f'{k} ({v})' for k, v in kinds.items())}",
                        card)

    def masters(self, msid: int, mtype: int, kinds: dict, blk, card, name: str) -> list[int]:
        kind = kinds.get(mtype)
        if kind == "partset":
            return self.part_set(msid, blk, card, name)
        if kind == "part":
            self.part(msid, blk, card, name)
            return [msid]
        raise blk.error(f"type {mtype} of {name}: wdem reads {', '.join(f'{k} ({v})' for k, v in kinds.items())}",
                        card)

    def _walls(self) -> None:
        wdem = self.wdem
        self.wall_of_part: dict[int, int] = {}
        for kind, ent in self.couplings:
            d, blk, card = ent.data, ent.block, ent.card
            if kind == "surface":
                spheres = self.selection(d["SLAVE"], d["STYPE"], {0: "nodeset", 1: "node", 2: "partset", 3: "part"},
                                         blk, card, "SLAVE")
                opts = _take(blk, blk.options, ("sfp", "deformable"))
                belt = None
                if d["LCVX"] or d["LCVY"] or d["LCVZ"]:
                    comps = [0.0 if d[k] == 0 else self.curve_or_constant(d[k], 1.0, blk, card + 1, k)
                             for k in ("LCVX", "LCVY", "LCVZ")]
                    belt = tuple(comps) if all(isinstance(c, float) for c in comps) else tuple(comps)
                with self.at(blk, card + 1):
                    coupling = wdem.SurfaceCoupling(fric_s=d["FRICS"], fric_d=d["FRICD"], damp=d["DAMP"],
                                                    bsort=d["BSORT"] or None, belt_velocity=belt,
                                                    sfp=opts.get("sfp", 1.0), spheres=spheres)
                for pid in self.masters(d["MASTER"], d["MTYPE"], {0: "partset", 1: "part"}, blk, card, "MASTER"):
                    self._add_mesh(pid, coupling, blk, card, bool(opts.get("deformable", False)))
            elif kind == "nts":
                spheres = self.selection(d["SSID"], d["SSTYP"], {4: "nodeset", 2: "partset", 3: "part"}, blk, card,
                                         "SSID")
                if d["DT"] != 0.0 and d["DT"] < NEVER:
                    raise blk.error(f"field DT = {d['DT']!r}: wdem's walls never die; leave it blank", card + 1)
                with self.at(blk, card + 1):
                    coupling = wdem.SurfaceCoupling(fric_s=d["FS"], fric_d=d["FD"], decay=d["DC"],
                                                    damp=d["VDC"] / 100.0, mode="node_to_surface",
                                                    sfp=d["SFS"] if d["SFS"] != 0.0 else 1.0, spheres=spheres)
                for pid in self.masters(d["MSID"], d["MSTYP"], {2: "partset", 3: "part"}, blk, card, "MSID"):
                    self._add_mesh(pid, coupling, blk, card, bool(_take(blk, blk.options, ("deformable",)).get(
                        "deformable", False)))
            elif kind == "beam":
                spheres = self.selection(d["SLAVE"], d["STYPE"], {0: "nodeset", 1: "node", 2: "partset", 3: "part"},
                                         blk, card, "SLAVE")
                with self.at(blk, card + 1):
                    coupling = wdem.SurfaceCoupling(fric_s=d["FRICS"], fric_d=d["FRICD"], damp=d["DAMP"],
                                                    bsort=d["BSORT"] or None, spheres=spheres)
                for pid in self.masters(d["MASTER"], d["MTYPE"], {0: "partset", 1: "part"}, blk, card, "MASTER"):
                    self._add_beams(pid, coupling, blk, card)
            else:  # constraint
                if d["DT"] != 0.0 and d["DT"] < NEVER:
                    raise blk.error(f"field DT = {d['DT']!r}: wdem's ties never end; leave it blank", card + 1)
                ids = self.selection(d["SSID"], d["SSTYP"], {4: "nodeset", 2: "partset", 3: "part"}, blk, card,
                                     "SSID")
                if ids is None:
                    raise blk.error("field SSID = 0: give the node set (SSTYP 4) of the spheres to tie", card)
                if isinstance(ids, tuple):
                    mats = np.array([self.scene.material_index(m) for m in ids])
                    ids = np.flatnonzero(np.isin(self.scene.sphere_arrays()["material"], mats)) if \
                        self.scene.num_spheres else np.zeros(0, dtype=np.int64)
                pids = self.masters(d["MSID"], d["MSTYP"], {2: "partset", 3: "part"}, blk, card, "MSID")
                for pid in pids:
                    if pid not in self.wall_of_part:
                        warnings.warn(f"{blk.file}:{blk.line}: *{blk.keyword}: part {pid} has no "
                                      "*DEFINE_DE_TO_SURFACE_COUPLING; it becomes a frictionless, undamped wall",
                                      stacklevel=4)
                        self._add_mesh(pid, wdem.SurfaceCoupling(), blk, card, False)
                    with self.at(blk, card):
                        self.scene.add_constraint(ids, self.wall_of_part[pid])

    def _add_mesh(self, pid, coupling, blk, card, deformable: bool) -> None:
        verts, faces = self.shells_of([pid], blk, card, "MASTER")
        motion = self.motion(pid, verts, faces)
        with self.at(blk, card):
            k = self.scene.add_mesh((verts, faces), coupling=coupling, motion=motion, deformable=deformable,
                                    name=self.parts[pid].data["heading"])
        self.wall_of_part.setdefault(pid, k)

    def _add_beams(self, pid, coupling, blk, card) -> None:
        segs, radius = [], []
        for v, bblk, cards in self.beam_chunks:
            sel = np.flatnonzero(v["PID"] == pid)
            if not sel.size:
                continue
            nodes = self.node_index(np.stack([v["N1"][sel], v["N2"][sel]], axis=1).reshape(-1), bblk,
                                    np.repeat(cards[sel], 2), "the beam")
            segs.append(nodes.reshape(-1, 2))
            ts = v["TS1"][sel].astype(np.float64)
            if np.any(ts == 0.0):
                sec = self.sections.get(self.parts[pid].data["SECID"])
                ts1 = sec.data.get("TS1", 0.0) if sec is not None and sec.data["kind"] == "beam" else 0.0
                if ts1 <= 0.0:
                    raise bblk.error(f"part {pid}: a beam needs its diameter TS1 (*SECTION_BEAM card 2 or "
                                     "*ELEMENT_BEAM_THICKNESS)", int(cards[sel][0]))
                ts = np.where(ts == 0.0, ts1, ts)
            radius.append(ts / 2.0)
        if not segs:
            raise blk.error(f"MASTER: part {pid} has no beam elements (*ELEMENT_BEAM)", card)
        s = np.concatenate(segs)
        used = np.unique(s)
        used = used[np.argsort(self.nid[used], kind="stable")]
        remap = np.full(len(self.nid), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        with self.at(blk, card):
            self.scene.add_beams(self.xyz[used], remap[s], np.concatenate(radius), coupling=coupling,
                                 name=self.parts[pid].data["heading"])

    def motion(self, pid: int, verts: np.ndarray, faces: np.ndarray):
        ents = [e for e in self.motions if e.data["PID"] == pid]
        if not ents:
            return None
        wdem = self.wdem
        trans = [0.0, 0.0, 0.0]
        seen_t = [False] * 3
        rot = None
        for ent in ents:
            d, blk, card = ent.data, ent.block, ent.card
            if d["VAD"] != 0:
                raise blk.error(f"field VAD = {d['VAD']}: wdem prescribes the velocity (VAD = 0) of a rigid wall",
                                card)
            if d["DEATH"] != 0.0 and d["DEATH"] < NEVER:
                raise blk.error(f"field DEATH = {d['DEATH']!r}: wdem's motion has no death time: end the curve at "
                                "zero instead", card)
            if d["LCID"] == 0:
                raise blk.error("field LCID = 0: the motion needs a velocity curve", card)
            value = self.curve_or_constant(d["LCID"], d["SF"], blk, card, "LCID")
            dof = d["DOF"]
            if dof in (1, 2, 3):
                if seen_t[dof - 1]:
                    raise blk.error(f"DOF {dof} of part {pid} is prescribed twice", card)
                seen_t[dof - 1] = True
                trans[dof - 1] = value
            elif dof in (5, 6, 7, 8):
                if rot is not None:
                    raise blk.error(f"part {pid}: wdem takes one rotation per wall (about one axis)", card)
                opts = _take(blk, blk.options, ("axis", "center"))
                if dof == 8:
                    if d["VID"] not in self.vectors:
                        raise blk.error(f"field VID = {d['VID']}: vector {d['VID']} is not defined (*DEFINE_VECTOR)",
                                        card)
                    vec = self.vectors[d["VID"]].data
                    center = (vec["XT"], vec["YT"], vec["ZT"])
                    axis = (vec["XH"] - vec["XT"], vec["YH"] - vec["YT"], vec["ZH"] - vec["ZT"])
                else:
                    axis = tuple(float(dof - 5 == k) for k in range(3))
                    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
                    area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
                    center = tuple((area[:, None] * (a + b + c) / 3.0).sum(0) / max(area.sum(), 1e-300))
                rot = (value, opts.get("axis", axis), opts.get("center", center), blk, card)
            else:
                raise blk.error(f"field DOF = {dof}: wdem reads 1, 2, 3 (translation) and 5, 6, 7, 8 (rotation "
                                "about x, y, z or the vector VID)", card)
        velocity = tuple(trans)
        blk, card = ents[0].block, ents[0].card
        kw = {"velocity": velocity}
        if rot is not None:
            kw.update(angular_velocity=rot[0], axis=rot[1], center=rot[2])
            blk, card = rot[3], rot[4]
        with self.at(blk, card):
            return wdem.RigidMotion(**kw)

    # ----- sources, region, bonds, pairs
    def _injections(self) -> None:
        import numpy as _np

        for ent in self.injections:
            d, blk = ent.data, ent.block
            mat = self.dem_material(d["PID"], blk, ent.card)
            opts = _take(blk, blk.options, ("orientation", "distribution", "sigma", "seed"))
            orient = opts.get("orientation")
            if orient is not None:
                orient = _np.asarray(orient, dtype=_np.float64)
                orient = orient.reshape(3, 3) if orient.size == 9 else orient
            t_end = math.inf if d["TEND"] >= NEVER else d["TEND"]
            with self.at(blk, ent.card):
                self.scene.add_injection(center=(d["XC"], d["YC"], d["ZC"]), size=(d["XL"], d["YL"]),
                                         mass_rate=d["RMASS"], rmin=d["RMIN"], rmax=d["RMAX"], material=mat,
                                         velocity=(d["VX"], d["VY"], d["VZ"]), orientation=orient,
                                         t_begin=d["TBEG"], t_end=t_end,
                                         distribution=opts.get("distribution", "uniform"), sigma=opts.get("sigma"),
                                         seed=int(opts.get("seed", 0)))

    def _active_region(self) -> None:
        ent = self.active
        if ent is None:
            return
        d, blk = ent.data, ent.block
        if d["TYPE"] != 2:
            raise blk.error(f"field TYPE = {d['TYPE']}: wdem's active region is a box (TYPE = 2, ID a *DEFINE_BOX)",
                            ent.card)
        if d["ID"] not in self.boxes:
            raise blk.error(f"field ID = {d['ID']}: box {d['ID']} is not defined (*DEFINE_BOX)", ent.card)
        b = self.boxes[d["ID"]].data
        opts = _take(blk, blk.options, ("outside",))
        with self.at(blk, ent.card):
            self.scene.add_active_region(lo=(b["XMN"], b["YMN"], b["ZMN"]), hi=(b["XMX"], b["YMX"], b["ZMX"]),
                                         margins=(d["XM"], d["YM"], d["ZM"]), outside=opts.get("outside", "delete"))

    def _bonds(self) -> None:
        wdem = self.wdem
        for kind, ent in self.bonds:
            d, blk, card = ent.data, ent.block, ent.card
            ids = self.selection(d["SID"], d["STYPE"], {0: "nodeset", 1: "node", 2: "partset", 3: "part"}, blk, card,
                                 "SID")
            if ids is None:
                raise blk.error("field SID = 0: give the spheres to bond (a node set, part or part set)", card)
            if isinstance(ids, tuple):
                mats = np.array([self.scene.material_index(m) for m in ids])
                ids = np.flatnonzero(np.isin(self.scene.sphere_arrays()["material"], mats))
            opts = _take(blk, blk.options, ("volume",))
            precrack = None
            if d["PRECRK"]:
                pids = [d["PRECRK"]] if d["CKTYPE"] == 1 else self.part_set(d["PRECRK"], blk, card + 2, "PRECRK")
                if d["CKTYPE"] == 1:
                    self.part(d["PRECRK"], blk, card + 2, "PRECRK")
                precrack = self.shells_of(pids, blk, card + 2, "PRECRK")
            if kind == "bond" and d["BDFORM"] == 1:
                if d["PRECRK"]:
                    raise blk.error("PRECRK applies to BDFORM = 2", card + 2)
                vals = [d[f"F{k}"] for k in range(1, 8)]
                with self.at(blk, card + 1):
                    model = wdem.ParallelBond(pbn=_or(vals[0], 0.0), pbs=_or(vals[1], 0.0), pbn_s=_or(vals[2], 0.0),
                                              pbs_s=_or(vals[3], 0.0), sfa=_or(vals[4], 1.0, zero=True),
                                              alpha=_or(vals[5], 0.0), maxgap=_or(vals[6], 1.0e-4))
                dim = d["DIM"] or 3
            elif kind == "bond" and d["BDFORM"] == 2:
                vals = [d[f"F{k}"] for k in range(1, 7)]
                if d["F7"] is not None:
                    raise blk.error(f"field 7 = {d['F7']!r}: BDFORM = 2 has six fields on card 2", card + 1)
                with self.at(blk, card + 1):
                    model = wdem.ElasticBond(pbk_sf=_or(vals[0], 1.0, zero=True), pbs_sf=_or(vals[1], 1.0, zero=True),
                                             fenrgk=_or(vals[2], 0.0), fenrgs=_or(vals[3], 0.0),
                                             bondr=_or(vals[4], 0.0), alpha=_or(vals[5], 0.0), precrack=precrack)
                dim = d["DIM"] or 3
            elif kind == "bond":
                raise blk.error(f"field BDFORM = {d['BDFORM']}: wdem reads 1 (parallel bonds) and 2 (elastic solid)",
                                card)
            else:
                with self.at(blk, card + 1):
                    model = wdem.ElasticBond(pbk_sf=d["PBK_SF"] or 1.0, pbs_sf=d["PBS_SF"] or 1.0, fenrgk=d["FRGK"],
                                             fenrgs=d["FRGS"], bondr=d["BONDR"], alpha=d["ALPHA"], precrack=precrack)
                dim = d["IDIM"] or 3
            with self.at(blk, card):
                self.scene.add_bonds(ids, model, dim=dim, volume=opts.get("volume"))

    def _pairs(self) -> None:
        for ent in self.pair:
            blk, o = ent.block, dict(ent.data)
            try:
                a, b = int(o.pop("pid_a")), int(o.pop("pid_b"))
            except (KeyError, TypeError, ValueError):
                raise blk.error("needs pid_a= and pid_b= (the two parts)") from None
            unknown = set(o) - set(_LAW_FIELDS)
            if unknown:
                raise blk.error(f"unknown option(s) {sorted(unknown)}; a pair law takes {', '.join(_LAW_FIELDS)}")
            ma, mb = self.dem_material(a, blk, 0, "pid_a"), self.dem_material(b, blk, 0, "pid_b")
            with self.at(blk, 0):
                self.scene.set_pair_contact(ma, mb, self.wdem.ContactModel(**o))

    def _build_options(self) -> dict:
        from ..scene import Scene

        out = {}
        if self.timestep is not None:
            d = self.timestep.data
            if d["DTINIT"] < 0.0 or d["TSSFAC"] < 0.0:
                raise self.timestep.block.error("DTINIT and TSSFAC must be >= 0", self.timestep.card)
            if d["DTINIT"] > 0.0:
                out["dt"] = float(d["DTINIT"])
            if d["TSSFAC"] > 0.0:
                out["dt_safety"] = float(d["TSSFAC"])
        if self.build_block is not None:
            allowed = set(inspect.signature(Scene.build).parameters) - {"self", "device"}
            blk = self.build_block.block
            for key, val in self.build_block.data.items():
                if key not in allowed:
                    raise blk.error(f"unknown build option {key!r} (Scene.build takes {', '.join(sorted(allowed))})")
                out[key] = val
        return out


_OPTION_KEYS = {"CONTROL_DISCRETE_ELEMENT", "DEFINE_DE_BY_PART", "DEFINE_DE_TO_SURFACE_COUPLING", "RIGIDWALL_PLANAR",
                "BOUNDARY_PRESCRIBED_MOTION_RIGID", "DEFINE_DE_INJECTION", "DEFINE_DE_ACTIVE_REGION", "DEFINE_DE_BOND",
                "DEFINE_DE_HBOND", "CONTACT_AUTOMATIC_NODES_TO_SURFACE"}


class _At:
    """Turn the ValueError/TypeError of a scene call into a DeckError at a block's line."""

    def __init__(self, blk: Block | None, card: int | None) -> None:
        self.blk, self.card = blk, card

    def __enter__(self):
        return self

    def __exit__(self, typ, exc, tb):
        if exc is None or isinstance(exc, DeckError) or not isinstance(exc, (ValueError, TypeError, IndexError)):
            return False
        if self.blk is None:
            raise DeckError(str(exc)) from exc
        raise self.blk.error(str(exc), self.card) from exc


def _take(blk: Block, options: dict, allowed: tuple) -> dict:
    opts = {k: v for k, v in options.items() if k != "__line__"}
    unknown = set(opts) - set(allowed)
    if unknown:
        file, line = options.get("__line__", (blk.file, blk.line))
        raise DeckError(f"*WDEM_OPTIONS of *{blk.keyword}: unknown option(s) {sorted(unknown)} (this keyword takes "
                        f"{', '.join(allowed) or 'none'})", file, line)
    return opts


def _law_options(blk: Block, options: dict) -> dict:
    return _take(blk, options, _LAW_OPTIONS)


def _or(v, default, zero: bool = False):
    if v is None or (zero and v == 0.0):
        return default
    return v


def _same_or_blank(blk, cards, a, b, name, what):
    bad = np.flatnonzero((b != 0.0) & (b != a))
    if bad.size:
        raise blk.error(f"field {name} = {b[bad[0]]!r} differs from {what}", int(cards[bad[0]]))
