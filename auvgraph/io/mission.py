"""Read and write mission directories (FORMAT.md, version 1).

:func:`load_mission` reads ``mission.json`` and every stream it names, and checks
everything (:mod:`auvgraph.io.validation`); any problem raises
:class:`~auvgraph.errors.MissionFormatError` naming the file, the line (1-based, the
header is line 1) and the problem. The loader only reads: it never writes into the
mission directory.

:func:`write_mission` writes into a temporary directory beside the target and
renames it into place at the end, so a failed or interrupted write leaves nothing.
Floats are written with ``repr`` (the shortest string that reads back to the same
double), so a write/load round trip is bit-exact and the same values always give
the same bytes.

:func:`read_csv_table` is the package's one CSV reader (results use it too). The
numbers are parsed by numpy's C parser in one pass; the slow line-by-line scan that
finds the exact line of a problem runs only when the fast pass fails.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import tempfile
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from auvgraph.errors import MissionFormatError
from auvgraph.io import validation
from auvgraph.io.tables import MISSION_FORMAT, STREAM_COLUMNS, STREAM_NAMES, Manifest, Mission, Origin, Table

MANIFEST_FILE = "mission.json"
#: mission.json is small; anything near this size is not a manifest.
MAX_MANIFEST_BYTES = 64 * 1024**2

# Control bytes other than tab, newline and carriage return mean a binary file.
_BINARY = re.compile(rb"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f]")
# What a numeric cell may look like (the forms numpy's parser accepts; Python's
# float() would also take "1_0" and non-ASCII digits, which numpy rejects).
_NUMBER = re.compile(
    r"\s*[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|nan|inf|infinity)\s*", re.IGNORECASE
)


# --------------------------------------------------------------------------- reading

def read_csv_table(
    path: str | Path,
    name: str,
    required_columns: tuple[str, ...] | list[str] = (),
    allow_nan: bool = False,
    *,
    label: str | Path | None = None,
) -> Table:
    """Read one CSV file of FORMAT.md into a :class:`Table` of float64 columns.

    Checks the text (not binary, not larger than
    :data:`~auvgraph.io.validation.MAX_FILE_BYTES`, a header row with unique names
    and every column of ``required_columns``, no empty or ``#`` comment lines, every
    row with as many cells as the header, every cell a number). With
    ``allow_nan=False`` every value must be finite; with ``allow_nan=True`` NaN and
    ±inf pass and the caller checks them. ``label`` is the file name used in error
    messages (default: ``path``). Extra columns are kept, in file order.
    """
    path = Path(path)
    label = str(path if label is None else label)
    raw = _read_bytes(path, label)
    # Deleting the bytes of plain numbers leaves a small residue (header, "nan",
    # stray characters) that the text checks can scan quickly.
    residue = raw.translate(None, _PLAIN_NUMBER_BYTES)
    _check_text(raw, residue, label)
    names, nrows, body = _read_header(raw, label)
    _require_columns(names, required_columns, label)
    if nrows > validation.MAX_ROWS:
        raise MissionFormatError(label, f"has {nrows} rows, more than the {validation.MAX_ROWS} allowed for one stream; is it a log of one mission?")
    data = _parse_numbers(path, raw, residue, names, nrows, label, body)
    if not allow_nan:
        bad = ~np.isfinite(data)
        if bad.any():
            row, col = np.argwhere(bad)[0]
            value = data[row, col]
            what = "NaN" if np.isnan(value) else repr(float(value))
            raise MissionFormatError(label, f"{names[col]} is {what}; values must be finite numbers in this file", validation.row_line(row))
    block = np.ascontiguousarray(data.T)
    return Table(name, {n: block[j] for j, n in enumerate(names)}, path)


_PLAIN_NUMBER_BYTES = b"0123456789.,+-eE\n"


def _line_at(raw: bytes, offset: int) -> int:
    """1-based line number of byte ``offset``."""
    return raw.count(b"\n", 0, offset) + 1


def _read_bytes(path: Path, label: str) -> bytes:
    """The file's bytes, refusing missing, special and huge files."""
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise MissionFormatError(label, "is missing") from None
    except OSError as exc:
        raise MissionFormatError(label, f"cannot be read ({exc.strerror})") from None
    if not path.is_file():
        raise MissionFormatError(label, "is not a regular file")
    if size > validation.MAX_FILE_BYTES:
        raise MissionFormatError(label, f"is {size / 1024**3:.1f} GiB, larger than the {validation.MAX_FILE_BYTES / 1024**3:.0f} GiB limit; it is not a mission log")
    try:
        return path.read_bytes()
    except OSError as exc:
        raise MissionFormatError(label, f"cannot be read ({exc.strerror})") from None


def _check_text(raw: bytes, residue: bytes, label: str) -> None:
    """Refuse binary data, non-UTF-8 bytes and bare carriage returns."""
    if _BINARY.search(residue):
        offset = _BINARY.search(raw).start()
        raise MissionFormatError(label, f"is a binary file (byte 0x{raw[offset]:02x}), not CSV text", _line_at(raw, offset))
    try:
        residue.decode("utf-8")
    except UnicodeDecodeError:
        try:
            raw.decode("utf-8")
            offset = None
        except UnicodeDecodeError as exc:
            offset = exc.start
        if offset is not None:
            raise MissionFormatError(label, "is not UTF-8 text (a binary file?)", _line_at(raw, offset)) from None
    if b"\r" in residue and raw.count(b"\r") != raw.count(b"\r\n"):
        offset = re.search(rb"\r(?!\n)", raw).start()
        raise MissionFormatError(label, "has a bare carriage return; lines must end with \\n (or \\r\\n)", _line_at(raw, offset))


def _read_header(raw: bytes, label: str) -> tuple[list[str], int, int]:
    """Header names, the number of data lines after it and the offset of the first."""
    if not raw:
        raise MissionFormatError(label, "is empty; a CSV file starts with its header row", 1)
    end = raw.find(b"\n")
    header = (raw if end < 0 else raw[:end]).decode("utf-8", errors="replace").removeprefix("\ufeff").removesuffix("\r")
    if end < 0 or end + 1 == len(raw):
        nrows = 0
    else:
        nrows = raw.count(b"\n", end + 1) + (0 if raw.endswith(b"\n") else 1)
    if not header.strip():
        raise MissionFormatError(label, "line 1 is empty; the first line must be the header row", 1)
    if header.lstrip().startswith("#"):
        raise MissionFormatError(label, "is a # comment line; comment lines are not allowed (the first line must be the header)", 1)
    names = [n.strip() for n in header.split(",")]
    if all(_NUMBER.fullmatch(n) for n in names):
        raise MissionFormatError(label, "has no header row (line 1 holds numbers, not column names)", 1)
    for j, n in enumerate(names):
        if not n:
            raise MissionFormatError(label, f"header column {j + 1} has no name", 1)
    seen = set()
    for n in names:
        if n in seen:
            raise MissionFormatError(label, f"column {n!r} appears twice in the header", 1)
        seen.add(n)
    return names, nrows, (len(raw) if end < 0 else end + 1)


def _require_columns(names: list[str], required: tuple[str, ...] | list[str], label: str) -> None:
    missing = [c for c in required if c not in names]
    if missing:
        plural = "s" if len(missing) > 1 else ""
        raise MissionFormatError(label, f"is missing the column{plural} {', '.join(missing)} (header: {','.join(names)})", 1)


#: A file at least this large is read by the compiled plain-number reader first
#: (:mod:`auvgraph.io.plain_numbers`, the same values to the bit); below it, by numpy's parser alone.
COMPILED_PARSE_MIN_BYTES = 4 * 1024**2


def _parse_numbers(path: Path, raw: bytes, residue: bytes, names: list[str], nrows: int, label: str,
                   body: int) -> np.ndarray:
    """(nrows, ncols) float64 array of the data lines, or an error naming the bad line.

    A large file whose cells are all plain decimal numbers is read by a compiled loop
    (:mod:`auvgraph.io.plain_numbers`, from ``body``, the offset of the first data line); any other, and any such file with a cell it does not
    take, by numpy's C parser in one pass. That skips empty lines, so a row count that
    differs from the number of lines also sends us to the slow scan.
    """
    ncols = len(names)
    if nrows == 0:
        return np.empty((0, ncols))
    if b"#" in residue:
        _locate_bad_line(raw, names, label)
    if len(raw) >= COMPILED_PARSE_MIN_BYTES:
        from auvgraph.io import plain_numbers  # Numba's import (~0.5 s) pays off on large files only

        data = plain_numbers.parse(memoryview(raw)[body:], nrows, ncols)
        if data is not None:
            return data
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data" on blank-only bodies
            data = np.loadtxt(path, delimiter=",", skiprows=1, comments=None, ndmin=2,
                              dtype=np.float64, encoding="utf-8")
    except (ValueError, UnicodeDecodeError) as exc:
        _locate_bad_line(raw, names, label)
        raise MissionFormatError(label, f"cannot be read as numbers ({exc})") from None
    if data.shape != (nrows, ncols):
        _locate_bad_line(raw, names, label)
        raise MissionFormatError(label, f"has {data.shape[0]} rows of {data.shape[1]} numbers, expected {nrows} rows of {ncols}")
    return data


def _locate_bad_line(raw: bytes, names: list[str], label: str) -> None:
    """Scan line by line for the first malformed row and raise for it (the slow path)."""
    ncols = len(names)
    lines = raw.decode("utf-8", errors="replace").split("\n")
    if lines and lines[-1] == "":
        lines.pop()  # the final newline
    for i, line in enumerate(lines[1:]):
        lineno = i + 2
        line = line.removesuffix("\r")
        if not line.strip():
            raise MissionFormatError(label, "is an empty line; empty lines are not allowed", lineno)
        if line.lstrip().startswith("#"):
            raise MissionFormatError(label, "is a # comment line; comment lines are not allowed", lineno)
        cells = line.split(",")
        if len(cells) != ncols:
            raise MissionFormatError(label, f"has {len(cells)} cells but the header has {ncols} columns (a ragged row)", lineno)
        for name, cell in zip(names, cells):
            if not _NUMBER.fullmatch(cell):
                shown = cell if len(cell) <= 40 else cell[:37] + "..."
                raise MissionFormatError(label, f"column {name}: {shown!r} is not a number", lineno)


def _read_manifest(root: Path) -> dict:
    file = root / MANIFEST_FILE
    label = str(file)
    if not file.is_file():
        raise MissionFormatError(label, "is missing; a mission directory holds mission.json (FORMAT.md)")
    if file.stat().st_size > MAX_MANIFEST_BYTES:
        raise MissionFormatError(label, f"is larger than {MAX_MANIFEST_BYTES // 1024**2} MiB; it is not a mission manifest")
    raw = file.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise MissionFormatError(label, "is not UTF-8 text (a binary file?)") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise MissionFormatError(label, f"is not valid JSON ({exc.msg})", exc.lineno) from None


def load_mission(path: str | Path) -> Mission:
    """Load and validate the mission directory ``path`` (FORMAT.md, version 1).

    Raises :class:`~auvgraph.errors.MissionFormatError` on the first problem; the
    checks are listed in :mod:`auvgraph.io.validation`. Streams absent from the
    manifest are absent from ``Mission.streams`` (``controls`` may be absent: the
    model-aided methods complain, not the loader). ``path`` may also name the
    mission's ``mission.json``. Rows that repeat the previous row exactly (a logger
    writing one sample twice) are dropped and listed in ``Mission.load_notes``
    (:func:`drop_exact_duplicates`); a repeated ``t`` with different values is an
    error naming its line. Never writes.
    """
    root = Path(path)
    if root.name == MANIFEST_FILE and root.is_file():
        root = root.parent  # the manifest itself was named: its directory is the mission
    if not root.exists():
        raise MissionFormatError(root, "mission directory does not exist")
    if not root.is_dir():
        raise MissionFormatError(root, "is not a directory; a mission is a directory holding mission.json")
    obj = _read_manifest(root)
    manifest_label = str(root / MANIFEST_FILE)
    validation.check_manifest(obj, manifest_label)
    streams: dict[str, Table] = {}
    load_notes: list[dict] = []
    for stream in STREAM_NAMES:
        rel = obj["streams"].get(stream)
        if rel is None:
            continue
        file = validation.check_stream_path(root, rel, stream, manifest_label)
        label = str(root / rel)
        table = read_csv_table(file, stream, STREAM_COLUMNS[stream], allow_nan=True, label=label)
        validation.check_stream(stream, table, label, allow_exact_duplicates=stream != "current_truth")
        table, note = drop_exact_duplicates(table, stream)
        if note is not None:
            load_notes.append(note)
        streams[stream] = table
    origin = obj.get("origin")
    manifest = Manifest(
        name=obj["name"],
        streams={s: obj["streams"][s] for s in STREAM_NAMES if s in obj["streams"]},
        description=obj.get("description", ""),
        origin=None if origin is None else Origin(float(origin["lat"]), float(origin["lon"])),
        format=obj["format"],
        extra={k: v for k, v in obj.items() if k not in validation.MANIFEST_KEYS},
    )
    return Mission(manifest, streams, root, load_notes=load_notes)


#: At most this many line numbers are listed in a duplicate-row note.
MAX_NOTED_LINES = 20


def drop_exact_duplicates(table: Table, stream: str) -> tuple[Table, dict | None]:
    """``table`` without the rows that repeat the previous row exactly, and a note.

    Such rows (same ``t`` and every value equal) are a logger writing one sample
    twice; they carry no information and FORMAT.md wants ``t`` strictly increasing,
    so the loader drops them (docs/conventions.md, "Time"). The note is a
    ``rejected``-list record ``{"stream", "t0", "t1", "reason", "rows", "lines"}``
    (file lines, header = line 1, the first :data:`MAX_NOTED_LINES`), or None when
    nothing was dropped.
    """
    dup = validation.exact_duplicate_rows(table)
    if not dup.any():
        return table, None
    rows = np.flatnonzero(dup)
    note = {"stream": stream, "t0": float(table.t[rows[0]]), "t1": float(table.t[rows[-1]]),
            "reason": f"{rows.size} row(s) repeating the previous row exactly (duplicated timestamp) "
                      "dropped at load",
            "rows": int(rows.size),
            "lines": [validation.row_line(r) for r in rows[:MAX_NOTED_LINES].tolist()]}
    return table.select(~dup), note


# --------------------------------------------------------------------------- writing

def format_csv(table: Table, columns: tuple[str, ...] = ()) -> str:
    """CSV text of ``table``: ``columns`` first (in order), then the rest in table order.

    Every value is written with ``repr(float(x))``, the shortest decimal that reads
    back to the same double (``nan``, ``inf`` and ``-0.0`` included).
    """
    names = [*columns, *(c for c in table.column_names if c not in columns)]
    cells = [list(map(float.__repr__, np.asarray(table[n], dtype=np.float64).tolist())) for n in names]
    lines = [",".join(names), *map(",".join, zip(*cells))]
    return "\n".join(lines) + "\n"


@contextmanager
def atomic_directory(out: str | Path, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary directory beside ``out``; rename it to ``out`` on success.

    On any exception (KeyboardInterrupt included) the temporary directory, and any
    parent directories created for ``out``, are removed and ``out`` is left as it was. An existing ``out`` raises
    FileExistsError unless ``overwrite``; it is then replaced only at the end.
    """
    out = Path(out)
    if os.path.lexists(out) and not overwrite:
        raise FileExistsError(f"{out} exists; choose another output or pass --force")
    created = [p for p in (out.parent, *out.parent.parents) if not p.exists()]
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    except BaseException:
        _remove_empty(created)
        raise
    try:
        yield tmp
        if os.path.lexists(out):
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".old", dir=out.parent))
            aside = old / "previous"
            os.rename(out, aside)
            try:
                os.rename(tmp, out)
            except BaseException:
                os.rename(aside, out)
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        _remove_empty(created)
        raise


def _remove_empty(directories: list[Path]) -> None:
    """Remove the parent directories a failed write created (innermost first), if empty."""
    for d in directories:
        try:
            d.rmdir()
        except OSError:
            break


def jsonable(obj):
    """``obj`` with numpy scalars and arrays turned into JSON types (non-finite floats -> null)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


def manifest_json(manifest: Manifest, stream_files: dict[str, str]) -> str:
    """The text of ``mission.json``: FORMAT.md keys in order, then ``Manifest.extra``."""
    obj: dict = {"format": MISSION_FORMAT, "name": manifest.name, "description": manifest.description}
    if manifest.origin is not None:
        obj["origin"] = {"lat": float(manifest.origin.lat), "lon": float(manifest.origin.lon)}
    obj["streams"] = dict(stream_files)
    for key, value in manifest.extra.items():
        if key in validation.MANIFEST_KEYS:
            raise ValueError(f"Manifest.extra must not hold the FORMAT.md key {key!r}")
        obj[key] = jsonable(value)
    return json.dumps(obj, indent=2, allow_nan=False) + "\n"


def write_mission(mission: Mission, path: str | Path, overwrite: bool = False) -> Path:
    """Write ``mission`` as the directory ``path`` (FORMAT.md), atomically.

    Each stream goes to ``<stream>.csv`` with the FORMAT.md columns first, then any
    extra columns; ``mission.json`` names exactly the files written. The contents
    are written as given (no plausibility checks: fault-injection scenarios may
    write what the loader refuses); FORMAT.md columns must be present. An existing
    ``path`` raises FileExistsError unless ``overwrite``.
    """
    for stream, table in mission.streams.items():
        if stream not in STREAM_COLUMNS:
            raise ValueError(f"unknown stream {stream!r}; FORMAT.md streams are {', '.join(STREAM_NAMES)}")
        missing = [c for c in STREAM_COLUMNS[stream] if c not in table]
        if missing:
            raise ValueError(f"stream {stream!r} lacks the FORMAT.md columns {missing}")
    files = {s: f"{s}.csv" for s in STREAM_NAMES if s in mission.streams}
    with atomic_directory(path, overwrite) as tmp:
        for stream, fname in files.items():
            (tmp / fname).write_text(format_csv(mission.streams[stream], STREAM_COLUMNS[stream]), encoding="utf-8")
        (tmp / MANIFEST_FILE).write_text(manifest_json(mission.manifest, files), encoding="utf-8")
    return Path(path)
