"""Tokenising LS-DYNA keyword decks: lines, keyword blocks, formats, ``*INCLUDE``, ``*PARAMETER``.

The input rules follow the LS-DYNA Keyword User's Manual (Vol. I, "General card format"):

- A line starting with ``*`` opens a keyword; the cards of its data follow, one per line.
- A line starting with ``$`` is a comment. ``$WDEM>`` is wdem's comment-card extension: the rest
  of the line is read as an ordinary line by wdem and ignored by LS-DYNA (see
  :mod:`wdem.lsdyna`), so a deck written by :func:`wdem.lsdyna.write_deck` stays an LS-DYNA deck.
- Fixed format: fields of fixed width (10 characters, 8 per card, unless a keyword says
  otherwise, e.g. ``*NODE``: 8, 16, 16, 16, 8, 8). A blank field takes the default.
- Long format: every field 20 characters wide, for the whole deck from ``*KEYWORD LONG=Y`` on, or
  for one keyword written with a ``+`` suffix (``*NODE +`` or ``*NODE+``; ``-`` forces the
  standard widths).
- Free format: a card containing a comma is split at the commas; empty entries are blank.
- ``*TITLE`` (one line), ``*KEYWORD``, ``*END`` (the rest of that file is not read),
  ``*INCLUDE`` (a file name, relative to the including file's folder; nested),
  ``*PARAMETER`` / ``*PARAMETER_EXPRESSION`` (``R name value``, ``I name value``; referenced in
  any numeric field as ``&name`` or ``-&name``).

Large blocks (``*NODE``, elements) are cut into fields with numpy on the byte buffer, not line
by line in Python.
"""

from __future__ import annotations

import ast
import io
import math
import operator
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["DeckError", "Block", "Field", "Source", "tokenize", "read_fields", "parse_options"]

SPACE, TAB, COMMA, AMP, UNDERSCORE = 32, 9, 44, 38, 95
EXTENSION = b"$WDEM>"


class DeckError(ValueError):
    """A keyword deck that wdem cannot read: the message names the file and line and what to change."""

    def __init__(self, message: str, file: str | os.PathLike | None = None, line: int | None = None) -> None:
        self.file = None if file is None else str(file)
        self.line = line
        self.reason = message
        where = f"{self.file}:{line}: " if self.file is not None and line is not None else (
            f"{self.file}: " if self.file is not None else "")
        super().__init__(where + message)


class Source:
    """One file's bytes with the start and end offset of each line (``\\r`` stripped)."""

    def __init__(self, path: Path, buf: bytes) -> None:
        self.path = path
        self.buf = buf
        self.arr = np.frombuffer(buf, dtype=np.uint8)
        nl = np.flatnonzero(self.arr == 10)
        starts = np.concatenate([[0], nl + 1]).astype(np.int64)
        ends = np.concatenate([nl, [len(buf)]]).astype(np.int64)
        if len(buf) and buf.endswith(b"\n"):
            starts, ends = starts[:-1], ends[:-1]
        if len(ends):
            cr = ends > starts
            cr[cr] = self.arr[ends[cr] - 1] == 13
            ends = ends - cr
        self.starts, self.ends = starts, ends

    def text(self, i: int) -> str:
        return self.buf[self.starts[i]:self.ends[i]].decode("latin-1")

    @property
    def name(self) -> str:
        return str(self.path)


@dataclass
class Block:
    """One keyword and its data cards.

    ``keyword``: the name as written, upper case, without ``*`` and format suffix
    (``"DEFINE_CURVE_TITLE"``); ``args``: the rest of the keyword line; ``rows``: the line
    indices of the data cards in ``src``; ``long``: long format; ``options``: the key=value
    pairs of a following ``*WDEM_OPTIONS`` block.
    """

    keyword: str
    args: str
    src: Source
    kw_row: int
    rows: np.ndarray
    long: bool
    options: dict = field(default_factory=dict)

    @property
    def file(self) -> str:
        return self.src.name

    @property
    def line(self) -> int:
        """1-based line number of the keyword line."""
        return int(self.kw_row) + 1

    def line_of(self, card: int) -> int:
        """1-based line number of data card ``card`` (or of the keyword line past the end)."""
        return int(self.rows[card]) + 1 if card < len(self.rows) else self.line

    def text(self, card: int) -> str:
        return self.src.text(int(self.rows[card]))

    def error(self, message: str, card: int | None = None) -> DeckError:
        return DeckError(f"*{self.keyword}: {message}", self.file, self.line if card is None else self.line_of(card))

    def __len__(self) -> int:
        return len(self.rows)


@dataclass(frozen=True)
class Field:
    """A field of a card: ``kind`` ``"i"`` (integer), ``"f"`` (real) or ``"s"`` (text);
    ``width`` in the standard format (long format: 20); ``default`` for a blank field
    (None: blank stays None); ``policy``: ``"use"`` (wdem honours it), ``"default"`` (wdem
    cannot honour it: any value but the default is an error) or ``"ignore"`` (accepted, no
    effect in wdem, documented in ``docs/coming_from_lsdyna.md``)."""

    name: str
    kind: str = "f"
    default: float | int | str | None = 0
    width: int = 10
    policy: str = "use"


# ---------------------------------------------------------------------------- numbers
_FORTRAN_EXP = re.compile(r"^([+-]?(?:\d+\.?\d*|\.\d+))([+-]\d+)$")


def _number(text: str) -> float:
    """A field's number, with LS-DYNA's Fortran exponent without ``e`` (``1.5-3``) accepted."""
    t = text.strip()
    if "_" in t or t.lower() in ("nan", "inf", "+inf", "-inf", "infinity", "-infinity", "+infinity"):
        raise ValueError(t)
    try:
        return float(t)
    except ValueError:
        m = _FORTRAN_EXP.match(t)
        if m:
            return float(f"{m.group(1)}e{m.group(2)}")
        raise


_OPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv,
        ast.Pow: operator.pow, ast.USub: operator.neg, ast.UAdd: operator.pos}
_FUNCS = {"sin": math.sin, "cos": math.cos, "tan": math.tan, "asin": math.asin, "acos": math.acos,
          "atan": math.atan, "sqrt": math.sqrt, "exp": math.exp, "log": math.log, "log10": math.log10,
          "abs": abs, "min": min, "max": max, "int": int, "float": float}


def _evaluate(expr: str, params: dict) -> float:
    """A ``*PARAMETER_EXPRESSION``: numbers, parameters, + - * / ** and the usual functions."""

    def ev(node):
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
            return node.value
        if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.left), ev(node.right))
        if isinstance(node, ast.UnaryOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.operand))
        if isinstance(node, ast.Name):
            key = node.id.lower()
            if key == "pi":
                return math.pi
            if key not in params:
                raise ValueError(f"unknown parameter {node.id!r}")
            return params[key]
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id.lower() in _FUNCS:
            return _FUNCS[node.func.id.lower()](*[ev(a) for a in node.args])
        raise ValueError(f"unsupported expression element {ast.dump(node)[:40]}")

    value = ev(ast.parse(expr.replace("^", "**").strip(), mode="eval"))
    if isinstance(value, complex) or not math.isfinite(float(value)):
        raise ValueError(f"the expression gives {value!r}")
    return value


def _param(text: str, params: dict, block: Block, card: int, name: str) -> float:
    t = text.strip()
    sign = -1.0 if t.startswith("-") else 1.0
    key = t.lstrip("+-").lstrip("&").strip().lower()
    if key not in params:
        raise block.error(f"field {name}: parameter {t!r} is not defined (define it with *PARAMETER)", card)
    value = params[key]
    if isinstance(value, str):
        raise block.error(f"field {name}: parameter {t!r} is text ({value!r}), a number is needed", card)
    return sign * value


# ---------------------------------------------------------------------------- fields
def _fixed_matrix(src: Source, rows: np.ndarray, width: int) -> np.ndarray:
    """The first ``width`` bytes of each row as a (n, width) uint8 array, blank padded."""
    n = len(rows)
    out = np.full((n, width), SPACE, dtype=np.uint8)
    if n == 0:
        return out
    starts, ends = src.starts[rows], src.ends[rows]
    lens = np.minimum(ends - starts, width)
    if n > 1 and np.all(lens == lens[0]):
        stride = np.diff(starts)
        if np.all(stride == stride[0]) and stride[0] >= lens[0]:
            s0, st, ln = int(starts[0]), int(stride[0]), int(lens[0])
            span = src.arr[s0:s0 + st * n]
            if span.size < st * n:
                span = np.concatenate([span, np.full(st * n - span.size, SPACE, dtype=np.uint8)])
            out[:, :ln] = span.reshape(n, st)[:, :ln]
            return out
    col = np.arange(width)
    chunk = max(1, (1 << 22) // max(width, 1))
    for a in range(0, n, chunk):
        b = min(n, a + chunk)
        idx = starts[a:b, None] + col[None, :]
        ok = col[None, :] < lens[a:b, None]
        vals = src.arr[np.minimum(idx, len(src.arr) - 1)]
        out[a:b] = np.where(ok, vals, SPACE)
    return out


def read_fields(block: Block, cards: np.ndarray | list[int], fields: list[Field], params: dict) -> dict:
    """The values of ``fields`` on the data cards ``cards`` (indices into ``block.rows``), vectorised.

    Returns ``{name: array}`` (int64, float64 or object for text); a blank field takes its
    default (``None`` defaults give an object array with None). Raises :class:`DeckError` naming
    the keyword, field, file and line for a field that is not a number, a card wider than its
    fields, a tab, or an undefined parameter.
    """
    cards = np.asarray(cards, dtype=np.int64)
    n = len(cards)
    rows = block.rows[cards] if n else np.zeros(0, dtype=np.int64)
    src = block.src
    widths = [20 if block.long else f.width for f in fields]
    total = sum(widths)
    values: dict[str, np.ndarray] = {}
    if n == 0:
        for f in fields:
            values[f.name] = np.zeros(0, dtype=_dtype(f))
        return values
    # which cards are free format (a comma anywhere on the line)
    free = np.zeros(n, dtype=bool)
    commas = None
    if b"," in src.buf:
        commas = _row_sums(src, rows, COMMA)
        free = commas > 0
    fixed_idx = np.flatnonzero(~free)
    free_idx = np.flatnonzero(free)
    # --- fixed-format cards, vectorised
    if fixed_idx.size:
        frows = rows[fixed_idx]
        lens = src.ends[frows] - src.starts[frows]
        for k in np.flatnonzero(lens > total):
            r = int(frows[k])
            tail = src.buf[src.starts[r] + total:src.ends[r]]
            if tail.strip():
                raise DeckError(
                    f"*{block.keyword}: the card is {int(lens[k])} characters wide but its {len(fields)} field(s) "
                    f"end at column {total} (fields of {'20' if block.long else 'the standard'} width); "
                    f"'{tail.decode('latin-1').strip()[:20]}' lies beyond: move it into its field or use commas",
                    block.file, r + 1)
        mat = _fixed_matrix(src, frows, total)
        if (mat == TAB).any():
            bad = np.flatnonzero(np.any(mat == TAB, axis=1))
            raise DeckError(f"*{block.keyword}: a tab character in a fixed-format card: use spaces (fields are "
                            f"{widths[0]} characters wide) or separate the fields with commas",
                            block.file, int(frows[bad[0]]) + 1)
        sp = (mat == AMP) | (mat == UNDERSCORE)
        special_rows = np.any(sp, axis=1) if sp.any() else None
        a = 0
        for f, w in zip(fields, widths):
            sub = mat[:, a:a + w]
            a += w
            values[f.name] = _convert_fixed(block, f, sub, frows, params, n, fixed_idx,
                                            None if special_rows is None else special_rows & np.any(sp[:, a - w:a], 1))
    # --- free-format cards (comma separated): a regular block at once, otherwise per line
    if free_idx.size:
        for f in fields:
            if f.name not in values:
                values[f.name] = _empty(f, n)
        if free_idx.size >= _FREE_VECTOR_MIN and _free_block(src, rows[free_idx], commas[free_idx], fields, values,
                                                             free_idx):
            return values
        for k in free_idx:
            card = int(cards[k])
            text = block.text(card)
            parts = text.split(",")
            while len(parts) > len(fields) and not parts[-1].strip():
                parts.pop()
            if len(parts) > len(fields):
                raise block.error(f"the card has {len(parts)} comma-separated values, but {len(fields)} field(s) "
                                  f"({', '.join(f.name for f in fields)})", card)
            for j, f in enumerate(fields):
                tok = parts[j].strip() if j < len(parts) else ""
                values[f.name][k] = _convert_token(block, f, tok, card, params)
    return values


_FREE_VECTOR_MIN = 64  # free-format cards below this count are read line by line
# the bytes a regular free-format block of plain numbers may hold: digits, signs, point, exponent
# letter, comma and blanks (text, &parameters, nan or inf go the line-by-line way, which also
# names the file and line of a bad field)
_FREE_OK = np.zeros(256, dtype=bool)
_FREE_OK[np.frombuffer(b"0123456789+-.eE, \t\r\n", dtype=np.uint8)] = True


def _row_sums(src: Source, rows: np.ndarray, byte: int) -> np.ndarray:
    """How many times ``byte`` occurs on each of the lines ``rows`` (one pass over their span)."""
    st, en = src.starts[rows], src.ends[rows]
    order = np.argsort(st, kind="stable")
    lo, hi = int(st.min()), int(en.max())
    ind = np.zeros(hi - lo + 1, dtype=np.int32)
    ind[:-1] = src.arr[lo:hi] == byte
    idx = np.empty(2 * len(rows), dtype=np.int64)
    idx[0::2], idx[1::2] = st[order] - lo, en[order] - lo
    sums = np.empty(len(rows), dtype=np.int64)
    sums[order] = np.add.reduceat(ind, idx)[0::2]
    sums[en == st] = 0
    return sums


def _free_block(src: Source, rows: np.ndarray, commas: np.ndarray, fields: list[Field], values: dict,
                where: np.ndarray) -> bool:
    """Read free-format cards that all hold the same number of comma-separated plain numbers in one
    numpy parse. Fills ``values[name][where]`` and returns True, or returns False (nothing
    changed) for a block that is not that regular: a blank entry, a card with another count, text,
    a parameter, a Fortran exponent without ``e``, a field that is not a finite number.

    The parse is :func:`numpy.loadtxt` (comma delimiter), which reads each entry whole as a
    number (blanks around it allowed) and refuses a blank entry or another count on a line."""
    c = int(commas[0])
    ntok = c + 1
    if ntok > len(fields) or np.any(commas != c) or any(f.kind == "s" for f in fields[:ntok]):
        return False
    st, en = src.starts[rows], src.ends[rows]
    gap = st[1:] - en[:-1]
    if np.all((gap == 1) | ((gap == 2) & (src.arr[en[:-1]] == 13))):
        text = src.buf[int(st[0]):int(en[-1])] + b"\n"
    else:
        text = b"\n".join(src.buf[int(a):int(b)] for a, b in zip(st.tolist(), en.tolist())) + b"\n"
    if not _FREE_OK[np.frombuffer(text, dtype=np.uint8)].all():
        return False
    try:  # numpy's C reader: each entry must be one whole number, the same count on every line
        vals = np.loadtxt(io.BytesIO(text), delimiter=",", dtype=np.float64, ndmin=2, comments=None)
    except ValueError:
        return False
    if vals.shape != (len(rows), ntok) or not np.isfinite(vals).all():
        return False
    cols = []
    for j, f in enumerate(fields[:ntok]):
        v = vals[:, j]
        if f.kind == "i":
            iv = v.astype(np.int64)
            if np.any(iv != v) or np.any(np.abs(v) > 2**53):
                return False
            v = iv
        cols.append((f, v))
    for f, v in cols:
        out = values[f.name]
        out[where] = v.tolist() if out.dtype == object else v
    return True


def _dtype(f: Field):
    if f.kind == "s" or f.default is None:
        return object
    return np.int64 if f.kind == "i" else np.float64


def _empty(f: Field, n: int) -> np.ndarray:
    dt = _dtype(f)
    if dt is object:
        return np.full(n, f.default, dtype=object)
    return np.full(n, f.default, dtype=dt)


def _convert_token(block: Block, f: Field, tok: str, card: int, params: dict):
    if not tok:
        return f.default
    if f.kind == "s":
        return tok
    if "&" in tok:
        v = _param(tok, params, block, card, f.name)
    else:
        try:
            v = _number(tok)
        except ValueError:
            raise block.error(f"field {f.name} = {tok!r} is not a number", card) from None
    return _checked(block, f, v, card)


def _checked(block: Block, f: Field, v: float, card: int):
    if not math.isfinite(v):
        raise block.error(f"field {f.name} = {v!r} is not finite", card)
    if f.kind == "i":
        if v != int(v) or abs(v) > 2**53:
            raise block.error(f"field {f.name} = {v!r} must be an integer (an id or a flag)", card)
        return int(v)
    return float(v)


def _convert_fixed(block: Block, f: Field, sub: np.ndarray, frows: np.ndarray, params: dict, n: int,
                   where: np.ndarray, special: np.ndarray | None) -> np.ndarray:
    out = _empty(f, n)
    w = sub.shape[1]
    txt = np.ascontiguousarray(sub).view(f"S{w}").ravel()
    nonblank = txt != b" " * w
    if not nonblank.any():
        return out
    full = bool(nonblank.all())
    pos = np.arange(len(txt)) if full else np.flatnonzero(nonblank)
    if f.kind == "s":
        for k, t in zip(pos, txt[pos]):
            out[where[k]] = t.decode("latin-1").strip()
        return out
    sel = txt if full else txt[pos]
    spec = None if special is None else special[pos]
    if spec is not None and spec.any():
        plain = np.flatnonzero(~spec)
        vals = np.empty(pos.size, dtype=np.float64)
        vals[plain] = _astype(block, f, sel[plain], frows[pos[plain]])
        for j in np.flatnonzero(spec):
            t = sel[j].decode("latin-1").strip()
            card = int(where[pos[j]])
            if "&" in t:
                vals[j] = _param(t, params, block, card, f.name)
            else:
                raise block.error(f"field {f.name} = {t!r} is not a number", card)
    else:
        vals = _astype(block, f, sel, frows[pos])
    bad = np.flatnonzero(~np.isfinite(vals))
    if bad.size:
        raise DeckError(f"*{block.keyword}: field {f.name} = {vals[bad[0]]!r} is not finite", block.file,
                        int(frows[pos[bad[0]]]) + 1)
    if f.kind == "i":
        iv = vals.astype(np.int64)
        bad = np.flatnonzero((iv != vals) | (np.abs(vals) > 2**53))
        if bad.size:
            raise DeckError(f"*{block.keyword}: field {f.name} = {vals[bad[0]]!r} must be an integer (an id or a "
                            "flag)", block.file, int(frows[pos[bad[0]]]) + 1)
        vals = iv
    dest = where if full else where[pos]
    if out.dtype == object:
        out[dest] = vals.tolist()
    elif full and len(where) == n:
        out = vals if out.dtype == vals.dtype else vals.astype(out.dtype)
        if not (where == np.arange(n)).all():
            tmp = _empty(f, n)
            tmp[where] = out
            out = tmp
    else:
        out[dest] = vals
    return out


def _astype(block: Block, f: Field, txt: np.ndarray, rows: np.ndarray) -> np.ndarray:
    try:
        return txt.astype(np.float64)
    except ValueError:
        vals = np.empty(len(txt), dtype=np.float64)
        for j, t in enumerate(txt):
            try:
                vals[j] = _number(t.decode("latin-1"))
            except ValueError:
                raise DeckError(f"*{block.keyword}: field {f.name} = {t.decode('latin-1').strip()!r} is not a number",
                                block.file, int(rows[j]) + 1) from None
        return vals


# ---------------------------------------------------------------------------- options
_OPT = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)=(\S*)")


def parse_options(text: str, block: Block, card: int) -> dict:
    """``key=value`` pairs of a wdem extension card: numbers, True/False/None, comma lists of
    numbers, or words."""
    out = {}
    rest = _OPT.sub("", text).strip()
    if rest:
        raise block.error(f"expected key=value pairs, got {rest[:40]!r}", card)
    for key, val in _OPT.findall(text):
        key = key.lower()
        if key in out:
            raise block.error(f"option {key} given twice", card)
        out[key] = _option_value(val, block, card, key)
    return out


def _option_value(val: str, block: Block, card: int, key: str):
    if val in ("True", "False"):
        return val == "True"
    if val == "None":
        return None
    if "," in val:
        try:
            return tuple(_finite(float(v)) for v in val.split(","))
        except ValueError:
            raise block.error(f"option {key}={val!r}: a comma list of finite numbers is needed", card) from None
    try:
        return int(val)
    except ValueError:
        pass
    try:
        return float(val)
    except ValueError:
        return val


def _finite(v: float) -> float:
    if not math.isfinite(v):
        raise ValueError(v)
    return v


# ---------------------------------------------------------------------------- tokenizer
@dataclass
class Tokens:
    """The blocks of a deck in order, with its title and parameters."""

    blocks: list
    title: str = ""
    params: dict = field(default_factory=dict)


_KEYLINE = re.compile(r"^\*([A-Za-z0-9_]+)\s*([+\-%]?)\s*(.*)$")


def tokenize(path: str | os.PathLike) -> Tokens:
    """Split a deck (and its ``*INCLUDE`` files) into keyword blocks; evaluate ``*PARAMETER``."""
    tokens = Tokens(blocks=[])
    _read_file(Path(path), tokens, stack=[], long=[False], include_from=None)
    _parameters(tokens)
    return tokens


def _read_file(path: Path, tokens: Tokens, stack: list, long: list, include_from) -> None:
    resolved = path.resolve()
    if resolved in stack:
        chain = " -> ".join(str(p) for p in [*stack, resolved])
        blk, card = include_from
        raise blk.error(f"*INCLUDE cycle: {chain}", card)
    try:
        buf = path.read_bytes()
    except OSError as exc:
        if include_from is None:
            raise DeckError(f"cannot read the deck: {exc.strerror or exc}", path) from None
        blk, card = include_from
        raise blk.error(f"cannot read the included file {str(path)!r}: {exc.strerror or exc} (relative paths are "
                        f"taken from the folder of {blk.file})", card) from None
    src = Source(path, buf)
    n = len(src.starts)
    arr = src.arr
    starts = src.starts.copy()
    nonempty = src.ends > starts
    first = np.zeros(n, dtype=np.uint8)
    first[nonempty] = arr[starts[nonempty]]
    # the comment-card extension: "$WDEM>" lines are read as if the prefix were absent
    cand = np.flatnonzero((first == ord("$")) & (src.ends - starts >= len(EXTENSION)))
    if cand.size:
        pre = arr[starts[cand][:, None] + np.arange(len(EXTENSION))[None, :]]
        ext = cand[np.all(pre == np.frombuffer(EXTENSION, dtype=np.uint8), axis=1)]
        if ext.size:
            starts[ext] += len(EXTENSION)
            ln = src.ends[ext] - starts[ext]
            lead = (ln > 0)
            sp = ext[lead][arr[starts[ext[lead]]] == SPACE]
            starts[sp] += 1  # one separating blank
            src.starts = starts
            nonempty = src.ends > starts
            first[:] = 0
            first[nonempty] = arr[starts[nonempty]]
    comment = first == ord("$")
    kw = np.flatnonzero(first == ord("*"))
    stack = [*stack, resolved]
    bounds = np.concatenate([kw, [n]])
    for i, k in enumerate(kw):
        text = src.text(int(k))
        m = _KEYLINE.match(text.rstrip())
        if m is None:
            raise DeckError(f"cannot read the keyword line {text.strip()[:40]!r}: expected *NAME", path, int(k) + 1)
        name, suffix, args = m.group(1).upper(), m.group(2), m.group(3).strip()
        data = np.arange(k + 1, bounds[i + 1], dtype=np.int64)
        data = data[~comment[data]]
        if name == "END":
            return
        if name == "KEYWORD":
            for tok in args.replace(",", " ").split():
                if tok.upper().startswith("LONG="):
                    flag = tok.split("=", 1)[1].upper()
                    if flag not in ("Y", "S", "N"):
                        raise DeckError(f"*KEYWORD {tok}: wdem reads LONG=Y (long format) or LONG=S (standard)",
                                        path, int(k) + 1)
                    long[0] = flag == "Y"
            continue
        blk = Block(name, args, src, int(k), data, long[0] if suffix == "" else suffix == "+")
        if name == "TITLE":
            tokens.title = blk.text(0).strip() if len(blk) else ""
            continue
        if name in ("INCLUDE", "INCLUDE_RELATIVE"):
            if len(blk) == 0:
                raise blk.error("missing card: the file name")
            for card in range(len(blk)):
                fname = blk.text(card).strip()
                if not fname:
                    continue
                inc = Path(fname)
                if not inc.is_absolute():
                    inc = path.parent / inc
                _read_file(inc, tokens, stack, long, (blk, card))
            continue
        if name == "WDEM_OPTIONS":
            if not tokens.blocks:
                raise blk.error("must follow the keyword whose options it gives")
            prev = tokens.blocks[-1]
            for card in range(len(blk)):
                for key, val in parse_options(blk.text(card), blk, card).items():
                    if key in prev.options:
                        raise blk.error(f"option {key} given twice for *{prev.keyword}", card)
                    prev.options[key] = val
            prev.options.setdefault("__line__", (blk.file, blk.line))
            continue
        tokens.blocks.append(blk)


_PARAM_FIELDS = [Field("PRMR1", "s", ""), Field("VAL1", "s", ""), Field("PRMR2", "s", ""), Field("VAL2", "s", ""),
                 Field("PRMR3", "s", ""), Field("VAL3", "s", ""), Field("PRMR4", "s", ""), Field("VAL4", "s", "")]


def _parameters(tokens: Tokens) -> None:
    """Evaluate ``*PARAMETER`` and ``*PARAMETER_EXPRESSION`` blocks (in deck order, before anything
    else reads a field) and remove them from the block list."""
    keep = []
    params = tokens.params
    for blk in tokens.blocks:
        base = blk.keyword
        if base in ("PARAMETER", "PARAMETER_LOCAL", "PARAMETER_GLOBAL"):
            for card in range(len(blk)):
                vals = read_fields(blk, [card], _PARAM_FIELDS, {})
                for j in range(1, 5):
                    head, val = vals[f"PRMR{j}"][0], vals[f"VAL{j}"][0]
                    if not head and not val:
                        continue
                    _define(blk, card, head, val, params, expression=False)
        elif base in ("PARAMETER_EXPRESSION", "PARAMETER_EXPRESSION_LOCAL"):
            for card in range(len(blk)):
                text = blk.text(card)
                if "," in text:
                    head, _, expr = text.partition(",")
                else:
                    head, expr = text[:20 if blk.long else 10], text[20 if blk.long else 10:]
                if head.strip():
                    _define(blk, card, head, expr, params, expression=True)
        else:
            keep.append(blk)
    tokens.blocks = keep


def _define(blk: Block, card: int, head: str, val: str, params: dict, expression: bool) -> None:
    head = head.strip()
    kind, name = head[:1].upper(), head[1:].strip().lower()
    if kind not in ("R", "I", "C") or not name or not re.fullmatch(r"[a-z_][a-z0-9_]*", name):
        raise blk.error(f"parameter {head!r}: write the type letter R, I or C followed by the name "
                        "(e.g. 'R rho')", card)
    if name in params:
        raise blk.error(f"parameter {name!r} is defined twice (duplicate id)", card)
    text = val.strip()
    try:
        if kind == "C":
            value = text
        elif expression:
            value = _evaluate(text, params)
        elif text.lstrip("+-").startswith("&"):
            value = _param(text, params, blk, card, name)
        else:
            value = _number(text)
    except (ValueError, ZeroDivisionError, OverflowError, TypeError, SyntaxError) as exc:
        raise blk.error(f"parameter {name!r} = {text!r} is not a number ({exc})", card) from None
    if kind == "I":
        if value != int(value):
            raise blk.error(f"integer parameter {name!r} = {text!r} is not an integer", card)
        value = int(value)
    elif kind == "R":
        value = float(value)
        if not math.isfinite(value):
            raise blk.error(f"parameter {name!r} = {text!r} is not finite", card)
    params[name] = value
