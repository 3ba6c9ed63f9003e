"""A compiled reader for the common case of a mission CSV body: plain decimal numbers only.

A logger writes cells such as ``-0.01542``, ``8e-05`` or ``1402.5``. Each is a sign, at most
15 significant digits and a power of ten within ±22; for those, ``m × 10^e`` (or ``m / 10^−e``)
with the integer m and the exact double 10^|e| is one correctly rounded IEEE operation
(Clinger's fast path), so the value is bit for bit what a correctly rounded parser (numpy's,
Python's ``float``) gives; ``nan`` (any case, signed) is read as they read it. :func:`parse`
reads such a body in one compiled pass (bluewater-1h's 22 MB IMU file: 0.11 s, against 0.70 s
with ``numpy.loadtxt`` measured beside it; docs/performance.md) and answers ``None`` at the
first cell it does not take (more digits, ``inf``, spaces, an empty cell, a ragged row), so the
caller reads the file the general way, with its error messages.
"""

from __future__ import annotations

import numpy as np

from auvgraph.compiled import compiled

#: The powers of ten that are exact doubles.
_POW10 = np.array([10.0 ** i for i in range(23)])
#: NaN and −NaN as numpy reads ``nan`` and ``-nan`` (the sign bit set in the second; Numba's own
#: ``-np.nan`` is folded to the positive one).
_NAN = np.array([np.nan, -np.nan])


@compiled
def _cell(body, pos: int, n: int, pow10, nan):
    """(value, position after the cell, 0) for the cell at ``pos``; (0, pos, 1) outside the fast path."""
    negative = False
    if pos < n and (body[pos] == 45 or body[pos] == 43):   # '-' '+'
        negative = body[pos] == 45
        pos += 1
    if pos + 2 < n and (body[pos] | 32) == 110 and (body[pos + 1] | 32) == 97 and (body[pos + 2] | 32) == 110:
        return nan[1 if negative else 0], pos + 3, 0   # 'nan' in any case
    mantissa = 0
    digits = 0          # significant digits taken (leading zeros not counted)
    any_digit = False
    scale = 0           # the power of ten of the mantissa's last digit
    fraction = False
    while pos < n:
        ch = body[pos]
        if 48 <= ch <= 57:
            any_digit = True
            if digits > 0 or ch != 48:
                digits += 1
                mantissa = mantissa * 10 + (ch - 48)
            if fraction:
                scale -= 1
        elif ch == 46 and not fraction:   # '.'
            fraction = True
        else:
            break
        pos += 1
    if not any_digit or digits > 15:   # 15 digits: below 2^53, an exact double
        return 0.0, pos, 1
    if pos < n and (body[pos] | 32) == 101:   # 'e' 'E'
        pos += 1
        exp_negative = False
        if pos < n and (body[pos] == 45 or body[pos] == 43):
            exp_negative = body[pos] == 45
            pos += 1
        exponent = 0
        exp_digits = 0
        while pos < n and 48 <= body[pos] <= 57 and exp_digits < 4:
            exponent = exponent * 10 + (body[pos] - 48)
            exp_digits += 1
            pos += 1
        if exp_digits == 0 or exp_digits == 4:
            return 0.0, pos, 1
        scale += -exponent if exp_negative else exponent
    if mantissa == 0:
        value = 0.0
    elif 0 <= scale <= 22:
        value = mantissa * pow10[scale]
    elif -22 <= scale < 0:
        value = mantissa / pow10[-scale]
    else:
        return 0.0, pos, 1
    return (-value if negative else value), pos, 0


@compiled
def _scan(body, nrows: int, ncols: int, pow10, nan, out) -> int:
    """Fill ``out`` (nrows, ncols) from ``body`` (uint8, the lines after the header); 0 when
    every cell was read, 1 at the first one outside the fast path or a layout that differs."""
    n = body.shape[0]
    pos = 0
    for r in range(nrows):
        for c in range(ncols):
            value, pos, bad = _cell(body, pos, n, pow10, nan)
            if bad:
                return 1
            out[r, c] = value
            if c < ncols - 1:   # a comma between cells, a line end after the last
                if pos >= n or body[pos] != 44:
                    return 1
                pos += 1
            else:
                if pos < n and body[pos] == 13:   # '\r\n'
                    pos += 1
                if pos < n:
                    if body[pos] != 10:
                        return 1
                    pos += 1
    return 0 if pos == n else 1


def parse(body, nrows: int, ncols: int) -> np.ndarray | None:
    """(nrows, ncols) float64 array of ``body`` (the bytes of the data lines after the header), or
    None where a cell or the layout is outside the plain-number form (the caller then reads it the
    general way)."""
    out = np.empty((nrows, ncols))
    status = _scan(np.frombuffer(body, dtype=np.uint8), int(nrows), int(ncols), _POW10, _NAN, out)
    return out if status == 0 else None


def load() -> None:
    """Compile (first use after install) or load (from the cache) the reader now (``make venv``
    compiles it with the other loops, so that a user's first large file does not wait for it)."""
    parse(b"0,1\n", 1, 2)
