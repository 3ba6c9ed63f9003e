"""The compiled plain-number reader of large mission files (auvgraph.io.plain_numbers).

- Wherever it reads a body, the values are numpy's to the bit (signs of zero and NaN included);
  it declines cells outside its fast path (more than 15 significant digits, exponents beyond
  ±22, inf, blanks) and layouts that differ, and never guesses.
- Through ``read_csv_table`` with the size limit at zero, every file reads as before and every
  malformed one is refused with the same message as numpy's path gives.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auvgraph.errors import MissionFormatError
from auvgraph.io import mission as mission_io
from auvgraph.io import plain_numbers


def _reference(text: str, ncols: int) -> np.ndarray:
    import io

    return np.loadtxt(io.StringIO(text), delimiter=",", comments=None, ndmin=2).reshape(-1, ncols)


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a).view(np.int64)


def _parse(text: str, nrows: int, ncols: int):
    return plain_numbers.parse(text.encode(), nrows, ncols)


CELLS = ["0", "-0", "-0.0", "+1.5", "1.", ".5", "-.25", "8e-05", "3.3E+01", "1e22", "-1e-22", "123456789012345",
         "0.000000123456789012345", "nan", "NaN", "-nan", "9.99999999999999e-7", "1402.5", "-9.82384"]


def test_every_plain_cell_is_numpys_to_the_bit():
    text = "\n".join(",".join(CELLS[(i + j) % len(CELLS)] for j in range(4)) for i in range(len(CELLS))) + "\n"
    got = _parse(text, len(CELLS), 4)
    assert got is not None
    assert np.array_equal(_bits(got), _bits(_reference(text, 4)))
    zero, nan, minus_nan = _parse("-0,nan,-nan\n", 1, 3)[0]
    assert zero == 0.0 and np.signbit(zero) and np.isnan(nan) and not np.signbit(nan) and np.signbit(minus_nan)


@pytest.mark.parametrize("cell", ["1234567890123456", "1e23", "1e-23", "inf", "-inf", " 1", "1 ", "", "1e", "1.2.3",
                                  "0x10", "1_0", "--1", "e5", "."])
def test_a_cell_outside_the_fast_path_is_declined(cell):
    assert _parse(f"1,{cell}\n", 1, 2) is None


@pytest.mark.parametrize("text, nrows", [("1,2\n3\n", 2), ("1,2\n3,4,5\n", 2), ("1,2\n\n", 2), ("1,2\n3,4\n", 1),
                                         ("1,2;3,4\n", 1), ("1,2\r3,4\n", 2)])
def test_a_layout_that_differs_is_declined(text, nrows):
    assert _parse(text, nrows, 2) is None


def test_the_last_line_may_lack_its_end_and_lines_may_end_in_crlf():
    assert np.array_equal(_parse("1,2\r\n3,4", 2, 2), [[1, 2], [3, 4]])


@settings(deadline=None, derandomize=True, database=None, max_examples=200)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=False, width=64), min_size=1, max_size=60),
       st.sampled_from(["{!r}", "{:.6g}", "{:.3e}", "{:.15g}", "{:.10f}", "{:.4E}"]))
def test_random_values_read_as_numpy_reads_them(values, form):
    """Any double in any of a logger's usual forms: read bit for bit as numpy does, or declined."""
    ncols = 3
    values = values + [0.0] * (-len(values) % ncols)
    cells = [form.format(v) for v in values]
    text = "\n".join(",".join(cells[i:i + ncols]) for i in range(0, len(cells), ncols)) + "\n"
    got = _parse(text, len(cells) // ncols, ncols)
    assert (got is not None) == all(_fast(c) for c in cells)
    if got is not None:
        assert np.array_equal(_bits(got), _bits(_reference(text, ncols)))


def _fast(cell: str) -> bool:
    """The fast path's rule, written apart: nan, or at most 15 significant digits and a power of
    ten of the last digit within ±22 (exponent of at most 3 digits)."""
    if cell.lower().lstrip("+-") == "nan":
        return True
    m = re.fullmatch(r"[+-]?(\d*)(?:\.(\d*))?(?:[eE]([+-]?\d{1,3}))?", cell)
    if not m or not (m[1] or m[2]):
        return False
    digits = (m[1] + (m[2] or "")).lstrip("0")
    return not digits or (len(digits) <= 15 and -22 <= int(m[3] or 0) - len(m[2] or "") <= 22)


@pytest.mark.parametrize("body", [
    "0.0,1,2\n0.01,nan,-0.0\n",
    "0.0,1,2\r\n0.01,3,4\r\n",
    "0.0,1,2\n0.01,1.2345678901234567,1e300\n",   # declined: read by numpy's parser
    "0.0,1,2\n0.01,3,4",
])
def test_a_file_reads_the_same_either_way(tmp_path, monkeypatch, body):
    path = tmp_path / "x.csv"
    path.write_text("t,a,b\n" + body)
    before = mission_io.read_csv_table(path, "x", allow_nan=True)
    monkeypatch.setattr(mission_io, "COMPILED_PARSE_MIN_BYTES", 0)
    after = mission_io.read_csv_table(path, "x", allow_nan=True)
    for name in ("t", "a", "b"):
        assert np.array_equal(_bits(before[name]), _bits(after[name]))


@pytest.mark.parametrize("body", [
    "0.0,1,2\n0.01,nan,3\n",      # NaN where values must be finite
    "0.0,1,2\n0.01,3\n",          # ragged
    "0.0,1,2\n\n0.02,3,4\n",      # empty line
    "0.0,1,2\n0.01,x,3\n",        # not a number
    "0.0,1,2\n0.01,3,4\n\n",      # a blank line at the end
    "0.0,1,2\n0.01, 3,4,5\n",     # a space and an extra cell
])
def test_a_malformed_file_gets_the_same_error_either_way(tmp_path, monkeypatch, body):
    path = tmp_path / "x.csv"
    path.write_text("t,a,b\n" + body)
    with pytest.raises(MissionFormatError) as before:
        mission_io.read_csv_table(path, "x")
    monkeypatch.setattr(mission_io, "COMPILED_PARSE_MIN_BYTES", 0)
    with pytest.raises(MissionFormatError) as after:
        mission_io.read_csv_table(path, "x")
    assert str(after.value) == str(before.value)
