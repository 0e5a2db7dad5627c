"""Card layouts of the keywords wdem reads: field names, kinds, widths, defaults and policies.

Names and order follow the LS-DYNA Keyword User's Manual (Vol. I) and the cards printed in
Karajan et al., "Interaction Possibilities of Bonded and Loose Particles in LS-DYNA" (sections
2.1-2.4). Widths are those of the standard format (long format: 20 for every field). A field's
policy says what wdem does with it: ``use``, ``default`` (it cannot be honoured: a value other
than the default is an error) or ``ignore`` (accepted without effect, for a stated reason).
"""

from __future__ import annotations

from .parser import Field

__all__ = ["LAYOUTS", "SUPPORTED", "IGNORED_REASONS", "NEVER"]

NEVER = 1.0e20  # LS-DYNA's "never" for death and end times; at or above it a time is infinite


def I(name, default=0, width=10, policy="use"):  # noqa: E743 - an integer field
    return Field(name, "i", default, width, policy)


def R(name, default=0.0, width=10, policy="use"):
    return Field(name, "f", default, width, policy)


def S(name, default="", width=80, policy="use"):
    return Field(name, "s", default, width, policy)


def D(name, kind="f", width=10):
    """A field wdem cannot honour: only its default (blank or 0) is accepted."""
    return Field(name, kind, 0 if kind == "i" else 0.0, width, "default")


def X(name, kind="f", width=10, default=0.0):
    """A field accepted without effect (see IGNORED_REASONS)."""
    return Field(name, kind, default, width, "ignore")


IGNORED_REASONS = {
    "MXNSC": "wdem's neighbour lists grow as needed",
    "BSORT": "safe mode re-searches walls before a sphere can reach an unseen triangle",
    "T1": "walls are the shells' mid-surfaces; the DEM coupling does not use the thickness",
    "SHELL": "shell formulation fields do not matter for a kinematic wall",
    "RIGID": "walls are kinematic: their material and constraints (RO, E, PR, CMO, CON1, CON2) do not act",
    "SPR": "an output flag",
    "DTMIN": "wdem's time step is constant",
    "SOLID": "the section of a DEM part is blank (paper 2.1)",
    "BEAM": "output flag",
    "IRIGID": "walls are kinematic",
    "LCINT": "curves are evaluated exactly, piecewise linear",
    "N3": "the orientation node of a beam does not matter for a capsule",
    "CONSTRAINT": "friction and penalty fields do not act on a tied sphere",
    "HBDFM": "wdem has one BDFORM 2 formulation (wdem.bonds.elastic)",
    "TT": "capsule beams are round: TS1 is the diameter",
}

_CONTROL_DE_1 = [R("NDAMP"), R("TDAMP"), R("FRIC"), R("FRICR"), R("NORMK", 0.01), R("SHEARK", 2.0 / 7.0), I("CAP"),
                 X("MXNSC", "i", default=0)]
_CONTROL_DE_2 = [R("GAMMA"), R("CAPVOL"), R("CAPANG")]

#: keyword -> list of cards (each a list of Fields); the reader decides repetition and options
LAYOUTS: dict[str, list[list[Field]]] = {
    "NODE": [[I("NID", 0, 8), R("X", 0.0, 16), R("Y", 0.0, 16), R("Z", 0.0, 16), I("TC", 0, 8), I("RC", 0, 8)]],
    "PART": [[S("HEADING")], [I("PID"), I("SECID"), I("MID"), D("EOSID", "i"), D("HGID", "i"), D("GRAV", "i"),
                              D("ADPOPT", "i"), D("TMID", "i")]],
    "SECTION_SOLID": [[I("SECID"), I("ELFORM", 1), D("AET", "i")]],
    "SECTION_SHELL": [[I("SECID"), X("ELFORM", "i"), X("SHRF"), X("NIP", "i"), X("PROPT"), X("QR_IRID", "i"),
                       D("ICOMP", "i"), X("SETYP", "i")],
                      [X("T1"), X("T2"), X("T3"), X("T4"), X("NLOC"), X("MAREA"), X("IDOF"), X("EDGSET")]],
    "SECTION_BEAM": [[I("SECID"), X("ELFORM", "i"), X("SHRF"), X("QR_IRID", "i"), X("CST"), X("SCOOR"), X("NSM")],
                     [R("TS1"), R("TS2"), X("TT1"), X("TT2"), X("NSLOC"), X("NTLOC")]],
    "MAT_ELASTIC": [[I("MID"), R("RO"), R("E"), R("PR"), D("DA"), D("DB"), D("K")]],
    "MAT_RIGID": [[I("MID"), X("RO"), X("E"), X("PR"), X("N"), X("COUPLE"), X("M"), X("ALIAS")],
                  [X("CMO"), X("CON1"), X("CON2")],
                  [X("LCO_A1"), X("A2"), X("A3"), X("V1"), X("V2"), X("V3")]],
    "ELEMENT_DISCRETE_SPHERE": [[I("NID", 0, 8), I("PID", 0, 8), R("MASS", 0.0, 16), R("INERTIA", 0.0, 16),
                                 R("RADIUS", 0.0, 16)]],
    "ELEMENT_SHELL": [[I("EID", 0, 8), I("PID", 0, 8), I("N1", 0, 8), I("N2", 0, 8), I("N3", 0, 8), I("N4", 0, 8),
                       D("N5", "i", 8), D("N6", "i", 8), D("N7", "i", 8), D("N8", "i", 8)]],
    "ELEMENT_BEAM": [[I("EID", 0, 8), I("PID", 0, 8), I("N1", 0, 8), I("N2", 0, 8), X("N3", "i", 8, 0),
                      D("RT1", "i", 8), D("RR1", "i", 8), D("RT2", "i", 8), D("RR2", "i", 8), D("LOCAL", "i", 8)]],
    "ELEMENT_BEAM_THICKNESS": [[R("TS1"), R("TS2"), X("TT1"), X("TT2"), X("NSLOC"), X("NTLOC")]],
    "CONTROL_DISCRETE_ELEMENT": [_CONTROL_DE_1, _CONTROL_DE_2],
    "DEFINE_DE_BY_PART": [[I("PID"), R("NDAMP", None), R("TDAMP", None), R("FRICS", None), R("FRICR", None),
                           R("NORMK", None), R("SHEARK", None)],
                          [R("GAMMA", None), R("VOL", None), R("ANG", None)]],
    "DEFINE_DE_TO_SURFACE_COUPLING": [[I("SLAVE"), I("MASTER"), I("STYPE"), I("MTYPE")],
                                      [R("FRICS"), R("FRICD"), R("DAMP"), X("BSORT", "i", default=0), I("LCVX"),
                                       I("LCVY"), I("LCVZ"), D("WEARC")]],
    "DEFINE_DE_TO_BEAM_COUPLING": [[I("SLAVE"), I("MASTER"), I("STYPE"), I("MTYPE")],
                                   [R("FRICS"), R("FRICD"), R("DAMP"), X("BSORT", "i", default=0)]],
    "DEFINE_DE_INJECTION": [[I("PID"), D("SID", "i"), R("XC"), R("YC"), R("ZC"), R("XL"), R("YL"), D("CID", "i")],
                            [R("RMASS"), R("RMIN"), R("RMAX"), R("VX"), R("VY"), R("VZ"), R("TBEG"),
                             R("TEND", NEVER)]],
    "DEFINE_DE_ACTIVE_REGION": [[I("ID"), I("TYPE", 2), R("XM"), R("YM"), R("ZM")]],
    "DEFINE_BOX": [[I("BOXID"), R("XMN"), R("XMX"), R("YMN"), R("YMX"), R("ZMN"), R("ZMX")]],
    "DEFINE_VECTOR": [[I("VID"), R("XT"), R("YT"), R("ZT"), R("XH"), R("YH"), R("ZH"), D("CID", "i")]],
    "DEFINE_DE_BOND": [[I("SID"), I("STYPE"), I("BDFORM", 1), I("DIM", 3)],
                       [R("F1"), R("F2"), R("F3"), R("F4"), R("F5"), R("F6"), R("F7")],
                       [I("PRECRK"), I("CKTYPE")]],
    "DEFINE_DE_HBOND": [[I("SID"), I("STYPE"), X("HBDFM", "i", default=0), I("IDIM", 3)],
                        [R("PBK_SF", 1.0), R("PBS_SF", 1.0), R("FRGK"), R("FRGS"), R("BONDR"), R("ALPHA")],
                        [I("PRECRK"), I("CKTYPE")]],
    "CONTACT_AUTOMATIC_NODES_TO_SURFACE": [
        [I("SSID"), I("MSID"), I("SSTYP", 4), I("MSTYP", 3), D("SBOXID", "i"), D("MBOXID", "i"), X("SPR", "i"),
         X("MPR", "i")],
        [R("FS"), R("FD"), R("DC"), D("VC"), R("VDC"), D("PENCHK", "i"), D("BT"), R("DT", NEVER)],
        [R("SFS", 1.0), R("SFM", 1.0), D("SST"), D("MST"), R("SFST", 1.0), R("SFMT", 1.0), R("FSF", 1.0),
         R("VSF", 1.0)]],
    "CONTACT_CONSTRAINT_NODES_TO_SURFACE": [
        [I("SSID"), I("MSID"), I("SSTYP", 4), I("MSTYP", 3), D("SBOXID", "i"), D("MBOXID", "i"), X("SPR", "i"),
         X("MPR", "i")],
        [X("FS"), X("FD"), X("DC"), X("VC"), X("VDC"), X("PENCHK", "i"), D("BT"), R("DT", NEVER)],
        [X("SFS", default=1.0), X("SFM", default=1.0), X("SST"), X("MST"), X("SFST", default=1.0),
         X("SFMT", default=1.0), X("FSF", default=1.0), X("VSF", default=1.0)]],
    "CONTACT_ID": [[I("CID"), S("HEADING", "", 70)]],
    "DEFINE_CURVE": [[I("LCID"), D("SIDR", "i"), R("SFA", 1.0), R("SFO", 1.0), R("OFFA"), R("OFFO"), D("DATTYP", "i"),
                      X("LCINT", "i", default=0)]],
    "CURVE_POINT": [[R("A", 0.0, 20), R("O", 0.0, 20)]],
    "LOAD_BODY": [[I("LCID"), R("SF", 1.0), D("LCIDDR", "i"), D("XC"), D("YC"), D("ZC"), D("CID", "i")]],
    "BOUNDARY_PRESCRIBED_MOTION_RIGID": [[I("PID"), I("DOF"), I("VAD"), I("LCID"), R("SF", 1.0), I("VID"),
                                          R("DEATH", NEVER), D("BIRTH")]],
    "BOUNDARY_SPC_NODE": [[I("NID"), D("CID", "i"), I("DOFX"), I("DOFY"), I("DOFZ"), I("DOFRX"), I("DOFRY"),
                           I("DOFRZ")]],
    "BOUNDARY_SPC_SET": [[I("NSID"), D("CID", "i"), I("DOFX"), I("DOFY"), I("DOFZ"), I("DOFRX"), I("DOFRY"),
                          I("DOFRZ")]],
    "INITIAL_VELOCITY": [[I("NSID"), D("NSIDEX", "i"), D("BOXID", "i"), D("IRIGID", "i"), D("ICID", "i")],
                         [R("VX"), R("VY"), R("VZ"), R("VXR"), R("VYR"), R("VZR")]],
    "INITIAL_VELOCITY_NODE": [[I("NID"), R("VX"), R("VY"), R("VZ"), R("VXR"), R("VYR"), R("VZR"), D("ICID", "i")]],
    "INITIAL_VELOCITY_GENERATION": [[I("ID"), I("STYP"), R("OMEGA"), R("VX"), R("VY"), R("VZ"), D("IVATN", "i"),
                                     D("ICID", "i")],
                                    [R("XC"), R("YC"), R("ZC"), R("NX"), R("NY"), R("NZ"), D("PHASE", "i"),
                                     D("IRIGID", "i")]],
    "SET_HEADER": [[I("SID"), X("DA1"), X("DA2"), X("DA3"), X("DA4"), X("SOLVER", "s")]],
    "SET_LIST": [[I(f"ID{k}") for k in range(1, 9)]],
    "RIGIDWALL_PLANAR": [[D("NSID", "i"), D("NSIDEX", "i"), D("BOXID", "i"), D("OFFSET"), D("BIRTH"),
                          R("DEATH", NEVER), X("RWKSF", default=1.0)],
                         [R("XT"), R("YT"), R("ZT"), R("XH"), R("YH"), R("ZH"), D("FRIC"), D("WVEL")]],
    "CONTROL_TERMINATION": [[R("ENDTIM"), D("ENDCYC", "i"), X("DTMIN"), D("ENDENG"), D("ENDMAS"), D("NOSOL", "i")]],
    "CONTROL_TIMESTEP": [[R("DTINIT"), R("TSSFAC"), X("ISDO", "i"), X("TSLIMT"), D("DT2MS"), D("LCTM", "i"),
                          X("ERODE", "i"), D("MS1ST", "i")]],
    "DAMPING_GLOBAL": [[I("LCID"), R("VALDMP"), R("STX", 1.0), R("STY", 1.0), R("STZ", 1.0), R("SRX", 1.0),
                        R("SRY", 1.0), R("SRZ", 1.0)]],
    "DATABASE_BINARY_D3PLOT": [[R("DT"), D("LCDT", "i"), X("BEAM", "i", default=0), I("NPLTC"), D("PSETID", "i")]],
}

#: every keyword read_deck takes (the base names; _TITLE and _ID options are accepted where LS-DYNA has them)
SUPPORTED = sorted(
    {k for k in LAYOUTS if k not in ("CURVE_POINT", "SET_HEADER", "SET_LIST", "CONTACT_ID", "LOAD_BODY",
                                     "ELEMENT_BEAM_THICKNESS")}
    | {"ELEMENT_DISCRETE_SPHERE_VOLUME", "ELEMENT_BEAM_THICKNESS", "LOAD_BODY_X", "LOAD_BODY_Y", "LOAD_BODY_Z",
       "SET_NODE_LIST", "SET_NODE_LIST_GENERATE", "SET_PART_LIST", "SET_SHELL_LIST", "KEYWORD", "TITLE", "END",
       "INCLUDE", "PARAMETER", "PARAMETER_EXPRESSION", "CONTACT_AUTOMATIC_NODES_TO_SURFACE_ID",
       "CONTACT_CONSTRAINT_NODES_TO_SURFACE_ID"})
