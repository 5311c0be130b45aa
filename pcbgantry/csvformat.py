"""Fast CSV of numeric columns: fixed decimals per column, formatted with numpy, not per value.

Each number is written as Python's ``f"{x:.{d}f}"`` writes it (``d`` the column's decimals), or
with ``trim_zeros`` the same with its trailing fractional zeros (and a bare point) dropped, as %g
does: ``1.500`` -> ``1.5``, ``2.000`` -> ``2``. The value is scaled to an integer count of
10^-d units (x 10^d, rounded half to even) and the digits are peeled off the whole column at once
(floor of v / 10 per digit position, exact in float64 below 2^48) into a byte matrix, one fixed-width field per column; padding
bytes (0) are dropped at the end in one pass. Measured: ~45 ns a value (1.25 us a row of 28
columns in blocks of 8192 rows) against ~650 ns a value for np.savetxt ('%.9g'), ~1 us for
``'%.3f' % x`` in a Python loop and ~4 us for numpy's float-to-string cast.

Exactness: x 10^d is one rounding away from the true product, so where the product lands within
two ulps of a half-way point (x = 0.0015 is just below 0.0015 in binary: Python writes 0.001, the
product is exactly 1.5) the value goes to Python's own formatting, as do NaN, infinities and
magnitudes of 2^48 units (2.8e14) or more. Those are rare, so the result equals Python's formatting of
every value at numpy speed.
"""

from __future__ import annotations

import io
from typing import BinaryIO, NamedTuple, Sequence

import numpy as np

_POW10 = 10 ** np.arange(19, dtype=np.int64)  # 1 .. 1e18
_EXACT_UNITS = float(2 ** 48)  # below this a count of units is exact and v / 10 floors right
_SPLIT = 134217729.0  # 2^27 + 1: Veltkamp splitting of a double into two 26-bit halves
_COMMA, _NEWLINE, _MINUS, _POINT, _ZERO = (ord(c) for c in ",\n-.0")
ROWS_PER_BLOCK = 8192  # rows formatted at a time: the byte matrices stay in cache (65536: 2x slower)


def python_format(x: float, decimals: int, trim_zeros: bool = False) -> str:
    """One value as this module writes it, by Python's own formatting (the reference)."""
    s = f"{x:.{decimals}f}"
    if trim_zeros and decimals > 0 and "." in s:
        s = s.rstrip("0").rstrip(".")
    return s


def _product_error(a: np.ndarray, b: float) -> np.ndarray:
    """e with a b = fl(a b) + e exactly (Dekker's two-product: Veltkamp splits, no FMA)."""
    p = a * b
    c = _SPLIT * a
    ah = c - (c - a)
    al = a - ah
    c = _SPLIT * b
    bh = c - (c - b)
    bl = b - bh
    return ((ah * bh - p) + ah * bl + al * bh) + al * bl


def _units(x: np.ndarray, decimals: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(|x| in 10^-d units, whole numbers as float64; negative sign; mask of the values Python
    must format: NaN, inf and the huge)."""
    if x.dtype.kind in "iu" and decimals == 0 and (len(x) == 0 or np.abs(x).max() < _EXACT_UNITS):
        return np.abs(x).astype(np.float64), x < 0, np.zeros(len(x), bool)
    x = np.asarray(x, dtype=np.float64)
    scale = 10.0 ** decimals  # exact for decimals <= 22
    y = np.abs(x * scale)
    special = ~(y < _EXACT_UNITS)
    if special.any():
        y[special] = 0.0
    r = np.rint(y)  # half to even, as Python rounds an exact tie
    # y = fl(|x| 10^d) is within half an ulp of the true product, and below 2^52 every
    # half-way point is a float at least an ulp from any other float, so only a y exactly on
    # one can round the wrong way: there the sign of the product's rounding error decides
    tie = np.flatnonzero(y - np.floor(y) == 0.5)
    if tie.size:
        e = _product_error(np.abs(x[tie]), scale)
        r[tie] = np.where(e > 0, np.ceil(y[tie]), np.where(e < 0, np.floor(y[tie]), r[tie]))
    neg = np.signbit(x)
    if special.any():
        r[special] = 0.0
        neg &= ~special
    return r, neg, special


def _field(x: np.ndarray, decimals: int, trim_zeros: bool) -> np.ndarray:
    """The column as a (width, n) byte matrix (one value per column of it: each character
    position is a contiguous row, so every step below is a fast row operation), 0 as padding."""
    n = len(x)
    a, neg, special = _units(x, decimals)
    d = decimals
    nmax = max(len(str(int(a.max()))) if n else 1, d + 1)  # digits, at least 0.xxx
    point = 1 if d else 0
    texts = [python_format(v, d, trim_zeros) for v in np.asarray(x)[special].tolist()] if special.any() else []
    width = max(1 + nmax + point, max((len(s) for s in texts), default=0))
    out = np.zeros((width, n), np.uint8)
    out[0] = neg
    out[0] *= _MINUS
    whole = nmax - d
    pos = [1 + k if k < whole else 1 + point + k for k in range(nmax)]  # digit k (left first) -> row
    v = a.copy()
    q = np.empty_like(v)
    rem = np.empty_like(v)
    for k in range(nmax - 1, -1, -1):  # units < 2^48: v / 10 is exact enough for floor
        np.divide(v, 10.0, out=q)
        np.floor(q, out=q)
        np.multiply(q, -10.0, out=rem)
        rem += v
        out[pos[k]] = rem
        v, q = q, v
    seen = np.zeros(n, bool)
    for k in range(nmax):
        row = out[pos[k]]
        if k < whole - 1:  # a leading zero is padding (the units digit always shows)
            seen |= row != 0
            row += _ZERO
            row *= seen
        else:
            row += _ZERO
    if d:
        out[1 + whole] = _POINT
        if trim_zeros:
            run = np.ones(n, bool)
            for k in range(nmax - 1, whole - 1, -1):  # trailing fractional zeros are padding
                row = out[pos[k]]
                run &= row == _ZERO
                row *= ~run
            out[1 + whole] *= ~run  # all zeros: no point either
    if texts:
        buf = b"".join(s.encode().ljust(width, b"\0") for s in texts)
        out[:, special] = np.frombuffer(buf, np.uint8).reshape(len(texts), width).T
    return out


class Labels(NamedTuple):
    """A text column as its distinct labels and a code per row (a move's kind, its source): each
    label is quoted and encoded once."""

    labels: Sequence[str]
    codes: np.ndarray

    @classmethod
    def of(cls, values) -> "Labels":
        """Labels of any sequence of strings (distinct values in order of first appearance)."""
        index: dict = {}
        codes = np.fromiter((index.setdefault(v, len(index)) for v in values), dtype=np.int64, count=len(values))
        return cls(list(index), codes)


def quote(text: str) -> str:
    """A CSV cell: quoted (quotes doubled) when it holds a comma, quote or line break."""
    return '"' + text.replace('"', '""') + '"' if any(c in text for c in ',"\n\r') else text


class _Encoded(NamedTuple):
    """A Labels column ready to write: (width, n_labels) bytes of the quoted, encoded labels (0
    as padding), and the code per row."""

    table: np.ndarray
    codes: np.ndarray

    @classmethod
    def of(cls, col: Labels) -> "_Encoded":
        enc = [quote(str(s)).encode("utf-8") for s in col.labels]
        if any(b"\0" in e for e in enc):
            raise ValueError("a CSV label holds a NUL byte")
        width = max((len(e) for e in enc), default=0)
        table = np.zeros((max(width, 1), max(len(enc), 1)), np.uint8)
        for j, e in enumerate(enc):
            table[:len(e), j] = np.frombuffer(e, np.uint8)
        return cls(table, np.asarray(col.codes, dtype=np.intp))


def format_rows(columns: Sequence, decimals: Sequence[int | None], trim_zeros: bool = False) -> bytes:
    """CSV rows (no header) of equal-length columns, every row ending in a newline: numeric
    column j with ``decimals[j]`` decimals, each value as :func:`python_format` writes it; a
    :class:`Labels` column (its decimals None) as its quoted labels."""
    if len(columns) != len(decimals):
        raise ValueError(f"{len(columns)} columns but {len(decimals)} decimals")
    if not columns:
        return b""
    fields = []
    for c, d in zip(columns, decimals):
        if isinstance(c, Labels):
            c = _Encoded.of(c)
        fields.append(c.table[:, c.codes] if isinstance(c, _Encoded) else _field(np.asarray(c), int(d), trim_zeros))
    n = fields[0].shape[1]
    if any(f.shape[1] != n for f in fields):
        raise ValueError("columns of different lengths")
    total = sum(f.shape[0] for f in fields) + len(fields)
    rows = np.empty((total, n), np.uint8)
    c = 0
    for j, f in enumerate(fields):
        rows[c:c + f.shape[0]] = f
        c += f.shape[0]
        rows[c] = _COMMA if j < len(fields) - 1 else _NEWLINE
        c += 1
    # row-major bytes (each CSV row's characters in order), padding dropped by bytes.translate
    # (1.4 ns a byte here against 1.7 for a boolean mask and 3-8 for np.compress)
    return rows.T.tobytes().translate(None, b"\0")


def write_rows(fh: BinaryIO, columns: Sequence, decimals: Sequence[int | None], trim_zeros: bool = False,
               rows_per_block: int = ROWS_PER_BLOCK) -> None:
    """:func:`format_rows` to binary file ``fh``, a block of rows at a time."""
    cols = [_Encoded.of(c) if isinstance(c, Labels) else c for c in columns]  # labels encoded once
    n = len(cols[0].codes if isinstance(cols[0], _Encoded) else cols[0]) if cols else 0
    for s in range(0, n, rows_per_block):
        block = [_Encoded(c.table, c.codes[s:s + rows_per_block]) if isinstance(c, _Encoded)
                 else c[s:s + rows_per_block] for c in cols]
        fh.write(format_rows(block, decimals, trim_zeros))


def csv_bytes(header: Sequence[str], columns: Sequence, decimals: Sequence[int | None],
              trim_zeros: bool = False) -> bytes:
    """A whole CSV (header line and rows) as bytes."""
    buf = io.BytesIO()
    write_csv(buf, header, columns, decimals, trim_zeros)
    return buf.getvalue()


def write_csv(fh: BinaryIO, header: Sequence[str], columns: Sequence, decimals: Sequence[int | None],
              trim_zeros: bool = False, rows_per_block: int = ROWS_PER_BLOCK) -> None:
    """Header line and rows to binary file ``fh``."""
    fh.write((",".join(header) + "\n").encode())
    write_rows(fh, columns, decimals, trim_zeros, rows_per_block)
