"""From a :class:`wdem.Scene` to a keyword deck: :func:`write_deck`.

Every number is written in the free (comma) format with the shortest repr that reads back to the
same float64, so that ``read_deck(write_deck(scene))`` builds a simulation whose run is bitwise
that of ``scene``. What LS-DYNA has no keyword for goes into wdem's comment-card extension
(``$WDEM>`` lines, see :mod:`wdem.lsdyna`): contact-law options (``clamp_normal``, ``rolling``,
``rolling_damping``), pair laws, build options, SFP, deformable walls, injection orientation,
distribution and seed, the active region's ``outside`` policy, the bond volume, and exact
rotation axes. Features with no deck form at all raise a :class:`DeckError` naming them:
Hertz-Mindlin contact (a law LS-DYNA's DEM does not have), a wall's own ``contact=`` law, and
motions given as Python callables.
"""

from __future__ import annotations

import inspect
import math
import os
from pathlib import Path

import numpy as np

from .keywords import NEVER
from .parser import DeckError

__all__ = ["write_deck"]


def _num(v) -> str:
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return str(int(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    f = float(v)
    if not math.isfinite(f):
        raise ValueError(f"write_deck: a non-finite value {f!r}")
    return repr(f)


def _card(*vals) -> str:
    parts = [_num(v) for v in vals]
    if len(parts) < 2:
        parts.append("")
    return ",".join(parts)


def _opt(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if v is None:
        return "None"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, (tuple, list, np.ndarray)):
        return ",".join(repr(float(x)) for x in np.asarray(v, dtype=np.float64).ravel())
    s = str(v)
    if not s or any(c.isspace() for c in s) or "=" in s:
        raise ValueError(f"write_deck: option value {s!r} cannot be written (no blanks or '=')")
    return s


class _Out:
    def __init__(self) -> None:
        self.lines: list[str] = []
        self.next = {"curve": 1, "set": 1, "vector": 1, "box": 1, "eid": 1, "bid": 1}

    def kw(self, name: str, *cards: str) -> None:
        self.lines.append(f"*{name}")
        self.lines.extend(cards)

    def options(self, **opts) -> None:
        opts = {k: v for k, v in opts.items()}
        if opts:
            self.lines.append("$WDEM> *WDEM_OPTIONS")
            self.lines.append("$WDEM> " + " ".join(f"{k}={_opt(v)}" for k, v in opts.items()))

    def ext(self, name: str, **opts) -> None:
        self.lines.append(f"$WDEM> *{name}")
        self.lines.append("$WDEM> " + " ".join(f"{k}={_opt(v)}" for k, v in opts.items()))

    def take(self, what: str) -> int:
        k = self.next[what]
        self.next[what] += 1
        return k

    def curve(self, times, values, title: str = "") -> int:
        lcid = self.take("curve")
        rows = [_card(t, v) for t, v in zip(np.asarray(times, dtype=np.float64).tolist(),
                                             np.asarray(values, dtype=np.float64).tolist())]
        self.kw("DEFINE_CURVE_TITLE" if title else "DEFINE_CURVE", *([title] if title else []),
                _card(lcid, 0, 1.0, 1.0, 0.0, 0.0), *rows)
        return lcid

    def constant(self, value: float, title: str = "") -> int:
        return self.curve([0.0], [value], title)

    def node_set(self, nids: np.ndarray) -> int:
        sid = self.take("set")
        ids = np.asarray(nids, dtype=np.int64)
        rows = [",".join(str(int(x)) for x in ids[k:k + 8]) + ("," if len(ids[k:k + 8]) == 1 else "")
                for k in range(0, len(ids), 8)]
        self.kw("SET_NODE_LIST", _card(sid), *rows)
        return sid

    def part_set(self, pids) -> int:
        sid = self.take("set")
        ids = list(pids)
        rows = [",".join(str(int(x)) for x in ids[k:k + 8]) + ("," if len(ids[k:k + 8]) == 1 else "")
                for k in range(0, len(ids), 8)]
        self.kw("SET_PART_LIST", _card(sid), *rows)
        return sid


def _rows(*cols) -> list[str]:
    """Comma rows of equal-length columns (ints stay ints), vectorised through tolist."""
    lists = [np.asarray(c).tolist() for c in cols]
    out = []
    for row in zip(*lists):
        out.append(",".join(str(x) if isinstance(x, int) else repr(x) for x in row))
    return out


def write_deck(scene, path: str | os.PathLike, *, title: str = "", end_time: float | None = None,
               output_interval: float | None = None, global_damping: float | None = None,
               **build_options) -> Path:
    """Write ``scene`` as an LS-DYNA keyword deck that :func:`read_deck` reads back to the same run.

    Args:
        scene: the :class:`wdem.Scene`.
        path: the deck to write (``.k``).
        title: ``*TITLE``.
        end_time: ``*CONTROL_TERMINATION`` ENDTIM [time] (None: not written).
        output_interval: ``*DATABASE_BINARY_D3PLOT`` DT [time] (None: not written).
        global_damping: ``*DAMPING_GLOBAL`` VALDMP [1/time], the bonded spheres'
            mass-proportional damping (``sim.bonds.global_damping``; None: not written).
        **build_options: :meth:`wdem.Scene.build` arguments (not ``device``): ``dt`` goes to
            ``*CONTROL_TIMESTEP`` DTINIT, ``dt_safety`` to TSSFAC, the others to wdem's
            ``*WDEM_BUILD`` extension card.

    Returns the path. Raises :class:`DeckError` for a scene feature with no deck form (named in
    the message).
    """
    from ..interactions.linear import ContactModel
    from ..scene import Scene

    allowed = set(inspect.signature(Scene.build).parameters) - {"self", "device"}
    unknown = set(build_options) - allowed
    if unknown:
        raise TypeError(f"write_deck: unknown build option(s) {sorted(unknown)}; Scene.build takes "
                        f"{', '.join(sorted(allowed))}")
    path = Path(path)
    o = _Out()
    L = o.lines
    L += ["$ LS-DYNA keyword deck written by wdem (wdem.lsdyna.write_deck), free format.",
          "$ Lines starting with '$WDEM>' are wdem's comment-card extension: LS-DYNA reads them as",
          "$ comments; wdem reads the rest of the line (see docs/coming_from_lsdyna.md, 'Keyword decks')."]
    o.kw("KEYWORD")
    if title:
        o.kw("TITLE", title)
    laws = [scene.contact, *scene.part_contacts.values(), *scene.pair_contacts.values()]
    for law in laws:
        if not isinstance(law, ContactModel):
            raise DeckError(f"write_deck: the contact law {type(law).__name__} has no LS-DYNA keyword (only "
                            "wdem.ContactModel, *CONTROL_DISCRETE_ELEMENT, can be written)", path)
    c = scene.contact
    o.kw("CONTROL_DISCRETE_ELEMENT", _card(c.ndamp, c.tdamp, c.fric, c.fricr, c.normk, c.sheark, c.cap, c.mxnsc),
         _card(c.gamma, c.capvol, c.capang))
    o.options(**_law_options(c))
    # ----- control and output
    if end_time is not None:
        o.kw("CONTROL_TERMINATION", _card(float(end_time)))
    dt, safety = build_options.pop("dt", None), build_options.pop("dt_safety", None)
    if dt is not None or safety is not None:
        o.kw("CONTROL_TIMESTEP", _card(0.0 if dt is None else float(dt), 0.0 if safety is None else float(safety)))
    if build_options:
        o.ext("WDEM_BUILD", **build_options)
    if output_interval is not None:
        o.kw("DATABASE_BINARY_D3PLOT", _card(float(output_interval)))
    if global_damping is not None:
        o.kw("DAMPING_GLOBAL", _card(0, float(global_damping)))
    for axis, g in enumerate(scene.gravity):
        if g != 0.0:
            lcid = o.constant(1.0, f"gravity {'xyz'[axis]}")
            o.kw(f"LOAD_BODY_{'XYZ'[axis]}", _card(lcid, -g))
    # ----- parts of the spheres
    mats = scene.materials
    o.kw("SECTION_SOLID_TITLE", "discrete spheres (blank section)", _card(1, 0))
    for k, m in enumerate(mats):
        o.kw("PART", m.name, _card(k + 1, 1, k + 1))
        o.kw("MAT_ELASTIC", _card(k + 1, m.density, m.youngs_modulus, m.poisson_ratio))
    for mi, law in sorted(scene.part_contacts.items()):
        for name in ("cap", "mxnsc"):
            if getattr(law, name) != getattr(c, name):
                raise DeckError(f"write_deck: part {mi + 1}'s law has {name} = {getattr(law, name)!r}, the scene's "
                                f"{getattr(c, name)!r}: *DEFINE_DE_BY_PART has no {name.upper()} field", path)
        o.kw("DEFINE_DE_BY_PART", _card(mi + 1, law.ndamp, law.tdamp, law.fric, law.fricr, law.normk, law.sheark),
             _card(law.gamma, law.capvol, law.capang))
        o.options(**{k: v for k, v in _law_options(law, always=True).items()})
    for (a, b), law in sorted(scene.pair_contacts.items()):
        o.ext("WDEM_PAIR_CONTACT", pid_a=a + 1, pid_b=b + 1,
              **{k: getattr(law, k) for k in ("ndamp", "tdamp", "fric", "fricr", "normk", "sheark", "cap", "mxnsc",
                                               "gamma", "capvol", "capang", "clamp_normal", "rolling",
                                               "rolling_damping")})
    # ----- spheres
    nid = 0
    sph_nid = np.zeros(0, dtype=np.int64)
    if scene.num_spheres:
        s = scene.sphere_arrays()
        n = len(s["radius"])
        sph_nid = np.arange(1, n + 1, dtype=np.int64)
        nid = n
        L.append("*NODE")
        L.extend(_rows(sph_nid, s["position"][:, 0], s["position"][:, 1], s["position"][:, 2]))
        L.append("*ELEMENT_DISCRETE_SPHERE")
        L.extend(_rows(sph_nid, s["material"].astype(np.int64) + 1, s["mass"], s["inertia"], s["radius"]))
        fixed = np.flatnonzero(s["fixed"])
        if fixed.size:
            sid = o.node_set(sph_nid[fixed])
            o.kw("BOUNDARY_SPC_SET", _card(sid, 0, 1, 1, 1, 1, 1, 1))
        moving = np.flatnonzero(np.any(s["velocity"] != 0.0, axis=1) | np.any(s["angular_velocity"] != 0.0, axis=1))
        if moving.size:
            v, w = s["velocity"][moving], s["angular_velocity"][moving]
            L.append("*INITIAL_VELOCITY_NODE")
            L.extend(_rows(sph_nid[moving], v[:, 0], v[:, 1], v[:, 2], w[:, 0], w[:, 1], w[:, 2]))
    # ----- planes
    for p in scene.planes:
        pt, nrm = np.asarray(p.point), np.asarray(p.normal)
        head = pt + nrm
        back = head - pt
        o.kw("RIGIDWALL_PLANAR", _card(0, 0), _card(*pt.tolist(), *head.tolist()))
        if not np.array_equal(back / float(np.linalg.norm(back)), nrm):
            o.options(normal=nrm)
    # ----- structures: meshes, beams, pre-cracks
    next_pid = len(mats) + 1
    shell_section = beam_section = False

    def shell_part(name, verts, faces, what) -> int:
        nonlocal next_pid, nid, shell_section
        if not shell_section:
            o.kw("SECTION_SHELL_TITLE", "walls (mid-surfaces)", _card(2), _card(0.0))
            shell_section = True
        pid = next_pid
        next_pid += 1
        o.kw("PART", name, _card(pid, 2, pid))
        o.kw("MAT_RIGID_TITLE", f"{what}: kinematic in wdem", _card(pid, 1.0, 1.0, 0.3), _card(0.0), _card(0.0))
        ids = np.arange(nid + 1, nid + 1 + len(verts), dtype=np.int64)
        nid += len(verts)
        L.append("*NODE")
        L.extend(_rows(ids, verts[:, 0], verts[:, 1], verts[:, 2]))
        f = ids[np.asarray(faces, dtype=np.int64)]
        eids = np.arange(o.next["eid"], o.next["eid"] + len(f), dtype=np.int64)
        o.next["eid"] += len(f)
        L.append("*ELEMENT_SHELL")
        L.extend(_rows(eids, np.full(len(f), pid), f[:, 0], f[:, 1], f[:, 2], f[:, 2]))
        return pid

    def selection(sel):
        """(SLAVE, STYPE) of a SurfaceCoupling.spheres selection."""
        if sel is None:
            return 0, 0
        if isinstance(sel, tuple):
            pids = [scene.material_index(m) + 1 for m in sel]
            return (pids[0], 3) if len(pids) == 1 else (o.part_set(pids), 2)
        return o.node_set(sph_nid[np.asarray(sel, dtype=np.int64)]), 0

    wall_pid = []
    for k, w in enumerate(scene.meshes):
        cp = w.coupling
        if cp.contact is not None:
            raise DeckError(f"write_deck: mesh wall {k} ({w.name!r}) has its own contact law (SurfaceCoupling("
                            "contact=...)), which no keyword expresses; give fric_s, fric_d and damp instead", path)
        pid = shell_part(w.name, w.vertices, w.faces, f"wall {k}")
        wall_pid.append(pid)
        if w.motion is not None:
            _motion(o, w.motion, pid, k, path)
        slave, stype = selection(cp.spheres)
        if cp.node_to_surface:
            o.kw("CONTACT_AUTOMATIC_NODES_TO_SURFACE", _card(slave, pid, {0: 4, 3: 3, 2: 2}[stype] if slave else 4, 3),
                 _card(cp.fric_s, cp.fric_d, cp.decay, 0.0, cp.damp * 100.0), _card(cp.sfp, 1.0))
            opts = {}
            if w.deformable:
                opts["deformable"] = True
            if (cp.damp * 100.0) / 100.0 != cp.damp:
                raise DeckError(f"write_deck: mesh wall {k}: DAMP {cp.damp!r} does not survive VDC = 100 DAMP "
                                "exactly; use the perimeter mode or a rounder value", path)
            o.options(**opts)
        else:
            belt = [0, 0, 0]
            bv = cp.belt_velocity
            if bv is not None:
                if isinstance(bv, tuple):
                    belt = [o.constant(x, f"belt {'xyz'[j]}") if x != 0.0 else 0 for j, x in enumerate(bv)]
                else:
                    belt = [o.curve(bv.times, bv.values[:, j], f"belt {'xyz'[j]}") for j in range(3)]
            o.kw("DEFINE_DE_TO_SURFACE_COUPLING", _card(slave, pid, stype, 1),
                 _card(cp.fric_s, cp.fric_d, cp.damp, cp.bsort or 0, *belt))
            opts = {}
            if cp.sfp != 1.0:
                opts["sfp"] = cp.sfp
            if w.deformable:
                opts["deformable"] = True
            o.options(**opts)
    for k, b in enumerate(scene.beams):
        cp = b.coupling
        if cp.contact is not None or cp.belt_velocity is not None or cp.node_to_surface or cp.sfp != 1.0:
            raise DeckError(f"write_deck: beam set {k}: *DEFINE_DE_TO_BEAM_COUPLING takes FRICS, FRICD, DAMP and "
                            "BSORT only (no contact=, belt velocity, node-to-surface mode or SFP)", path)
        if not beam_section:
            o.kw("SECTION_BEAM_TITLE", "capsule beams (diameter per element)", _card(3, 1), _card(0.0, 0.0))
            beam_section = True
        pid = next_pid
        next_pid += 1
        o.kw("PART", b.name, _card(pid, 3, pid))
        o.kw("MAT_RIGID_TITLE", f"beam set {k}: kinematic in wdem", _card(pid, 1.0, 1.0, 0.3), _card(0.0), _card(0.0))
        ids = np.arange(nid + 1, nid + 1 + len(b.points), dtype=np.int64)
        nid += len(b.points)
        L.append("*NODE")
        L.extend(_rows(ids, b.points[:, 0], b.points[:, 1], b.points[:, 2]))
        seg = ids[b.segments.astype(np.int64)]
        L.append("*ELEMENT_BEAM_THICKNESS")
        for j in range(len(seg)):
            e = o.take("eid")
            L.append(_card(e, pid, int(seg[j, 0]), int(seg[j, 1])))
            L.append(_card(2.0 * float(b.radius[j]), 2.0 * float(b.radius[j])))
        slave, stype = selection(cp.spheres)
        o.kw("DEFINE_DE_TO_BEAM_COUPLING", _card(slave, pid, stype, 1), _card(cp.fric_s, cp.fric_d, cp.damp,
                                                                              cp.bsort or 0))
    for ids, wall in scene.constraints:
        sid = o.node_set(sph_nid[np.asarray(ids, dtype=np.int64)])
        o.kw("CONTACT_CONSTRAINT_NODES_TO_SURFACE", _card(sid, wall_pid[wall], 4, 3))
    # ----- sources and region
    for inj in scene.injections:
        pid = scene.material_index(inj.material) + 1
        t_end = NEVER if math.isinf(inj.t_end) else inj.t_end
        if not math.isinf(inj.t_end) and inj.t_end >= NEVER:
            raise DeckError(f"write_deck: an injection's t_end {inj.t_end!r} is at or beyond LS-DYNA's 'never' "
                            f"({NEVER:g}); use math.inf", path)
        o.kw("DEFINE_DE_INJECTION", _card(pid, 0, *inj.center.tolist(), *inj.size.tolist(), 0),
             _card(inj.mass_rate, inj.rmin, inj.rmax, *inj.velocity.tolist(), inj.t_begin, t_end))
        opts = {"sigma": inj.sigma, "seed": int(inj.seed)}
        if inj.distribution != "uniform":
            opts["distribution"] = inj.distribution
        if inj.orientation is not None:
            opts["orientation"] = np.asarray(inj.orientation, dtype=np.float64).ravel()
        o.options(**opts)
    ar = scene.active_region
    if ar is not None:
        box = o.take("box")
        o.kw("DEFINE_BOX", _card(box, ar.lo[0], ar.hi[0], ar.lo[1], ar.hi[1], ar.lo[2], ar.hi[2]))
        o.kw("DEFINE_DE_ACTIVE_REGION", _card(box, 2, *np.asarray(ar.margins).tolist()))
        if ar.outside != "delete":
            o.options(outside=ar.outside)
    # ----- bonds
    from ..bonds.models import ParallelBond

    for ids, model, dim, volume in scene.bonds:
        sid = o.node_set(sph_nid[np.asarray(ids, dtype=np.int64)])
        if isinstance(model, ParallelBond):
            o.kw("DEFINE_DE_BOND", _card(sid, 0, 1, dim),
                 _card(model.pbn, model.pbs, model.pbn_s, model.pbs_s, model.sfa, model.alpha, model.maxgap))
        else:
            crack = 0
            if model.precrack is not None:
                crack = shell_part("pre-crack", model.precrack[0], model.precrack[1], "pre-crack")
            o.kw("DEFINE_DE_BOND", _card(sid, 0, 2, dim),
                 _card(model.pbk_sf, model.pbs_sf, model.fenrgk, model.fenrgs, model.bondr, model.alpha),
                 _card(crack, 1 if crack else 0))
        if volume is not None:
            o.options(volume=float(volume))
    o.kw("END")
    path.write_text("\n".join(L) + "\n")
    return path


def _law_options(law, always: bool = False) -> dict:
    out = {}
    if always or law.clamp_normal is not True:
        out["clamp_normal"] = law.clamp_normal
    if always or law.rolling != "constant":
        out["rolling"] = law.rolling
    if always or law.rolling_damping != 0.3:
        out["rolling_damping"] = law.rolling_damping
    return out


def _motion(o: _Out, motion, pid: int, k: int, path: Path) -> None:
    from ..curves import Curve

    if motion.function is not None:
        raise DeckError(f"write_deck: mesh wall {k} moves by a Python callable (RigidMotion(function=...)), which no "
                        "keyword expresses; give the velocity as wdem.Curve time curves", path)
    cards = []
    v = motion.velocity
    if isinstance(v, Curve):
        for j in range(3):
            cards.append(_card(pid, j + 1, 0, o.curve(v.times, v.values[:, j], f"wall {k} velocity {'xyz'[j]}"),
                               1.0, 0))
    else:
        for j, x in enumerate(v):
            if x != 0.0:
                cards.append(_card(pid, j + 1, 0, o.constant(x, f"wall {k} velocity {'xyz'[j]}"), 1.0, 0))
    w = motion.angular_velocity
    rotating = isinstance(w, Curve) or w != 0.0 or tuple(motion.axis) != (0.0, 0.0, 1.0) or \
        tuple(motion.center) != (0.0, 0.0, 0.0)
    if rotating:
        lcid = o.curve(w.times, w.values[:, 0], f"wall {k} spin") if isinstance(w, Curve) else \
            o.constant(float(w), f"wall {k} spin")
        vid = o.take("vector")
        c, a = np.asarray(motion.center), np.asarray(motion.axis)
        o.kw("DEFINE_VECTOR", _card(vid, *c.tolist(), *(c + a).tolist()))
        cards.append(_card(pid, 8, 0, lcid, 1.0, vid))
    if not cards:  # a motion of zero velocity: keep it (the wall is then moving-capable)
        cards.append(_card(pid, 1, 0, o.constant(0.0, f"wall {k} velocity x"), 1.0, 0))
    o.kw("BOUNDARY_PRESCRIBED_MOTION_RIGID", *cards)
    if rotating:
        o.options(axis=np.asarray(motion.axis), center=np.asarray(motion.center))
