"""Reading measured frequency responses from CSV files (the model does no I/O).

A spectrum analyser's swept-sine export becomes a validated
:class:`model.identify.FRFData`. The file needs a header row; then one row per
frequency. With the columns ``freq_hz,re,im`` nothing else has to be said::

    # optional comment lines start with '#'
    freq_hz,re,im
    10.0,0.05171,-0.00012
    ...

Other layouts are named: any column names (``freq_col``, ``re_col``,
``im_col``), or magnitude and phase (``mag_col``, ``phase_col``) with the
magnitude linear or in dB and the phase in degrees or radians. Header names
match case-insensitively; extra columns (e.g. coherence) are ignored.
Delimiters ``,``, ``;``, tab or whitespace are recognised from the header.

Every problem is a ``ValueError`` that names the file, the row (1-based line
number in the file, the header counted) and the column, and says how to fix
it.
"""

from __future__ import annotations

import csv
import os
import stat
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pmbc.model.identify import FRFData, FRFDataError

__all__ = ["MAX_FRF_BYTES", "read_bounded", "FRFLayout", "read_frf", "parse_frf_text"]

_FLAG_HINT = ("name the columns (pmbc identify --freq COL --re COL --im COL, or --mag COL --phase COL "
              "for magnitude and phase)")
_BINARY_SNIFF = 8192


@dataclass(frozen=True)
class FRFLayout:
    """Which columns of the file hold what, and in which units.

    Parameters
    ----------
    freq_col : str
        Frequency column, in Hz.
    re_col, im_col : str
        Real and imaginary parts (used unless ``mag_col``/``phase_col`` are given).
    mag_col, phase_col : str or None
        Magnitude and phase columns; give both for magnitude/phase data.
    mag_unit : "linear" or "db"
    phase_unit : "deg" or "rad"
    delimiter : str or None
        ``","``, ``";"``, ``"\\t"`` or ``"whitespace"``; None: from the header.
    """

    freq_col: str = "freq_hz"
    re_col: str = "re"
    im_col: str = "im"
    mag_col: str | None = None
    phase_col: str | None = None
    mag_unit: str = "linear"
    phase_unit: str = "deg"
    delimiter: str | None = None

    def __post_init__(self):
        if (self.mag_col is None) != (self.phase_col is None):
            given, missing = ("mag", "phase") if self.phase_col is None else ("phase", "mag")
            raise ValueError(
                f"magnitude/phase data need both columns: --{given} is given but --{missing} is not"
            )
        for name in ("mag_unit", "phase_unit"):  # "dB" and "Deg" are the usual spellings
            value = getattr(self, name)
            if isinstance(value, str):
                object.__setattr__(self, name, value.strip().lower())
        if self.mag_unit not in ("linear", "db"):
            raise ValueError(f"mag_unit = {self.mag_unit!r} is not 'linear' or 'db'")
        if self.phase_unit not in ("deg", "rad"):
            raise ValueError(f"phase_unit = {self.phase_unit!r} is not 'deg' or 'rad'")
        if self.delimiter not in (None, ",", ";", "\t", "whitespace"):
            raise ValueError(f"delimiter = {self.delimiter!r} is not ',', ';', a tab or 'whitespace'")

    @property
    def polar(self) -> bool:
        return self.mag_col is not None

    def roles(self) -> dict:
        """``{field of FRFData constructor: column name}``."""
        if self.polar:
            return {"freq_hz": self.freq_col, "magnitude": self.mag_col, "phase": self.phase_col}
        return {"freq_hz": self.freq_col, "re": self.re_col, "im": self.im_col}


def _decode(raw: bytes, name: str) -> str:
    if not raw.strip():
        raise ValueError(
            f"{name}: the file is empty; expected a header row such as 'freq_hz,re,im' and one row per frequency"
        )
    nul = raw.find(b"\x00", 0, _BINARY_SNIFF)
    if nul >= 0:
        raise ValueError(
            f"{name}: not a text file (NUL byte at offset {nul}); export the FRF as CSV text with a header row"
        )
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        # Analyser exports in Latin-1 / cp1252 (a degree sign in the header) are still text.
        text = raw.decode("latin-1")
    sample = text[:_BINARY_SNIFF]
    control = sum(1 for ch in sample if ord(ch) < 32 and ch not in "\t\r\n\f")
    if control > 0.01 * len(sample):
        raise ValueError(f"{name}: not a text file ({control} control characters in the first "
                         f"{len(sample)}); export the FRF as CSV text with a header row")
    return text


def _split(line: str, delimiter: str) -> list:
    if delimiter == "whitespace":
        return line.split()
    return [c.strip() for c in next(csv.reader([line], delimiter=delimiter))]


def _guess_delimiter(header: str) -> str:
    for d in ("\t", ";", ","):
        if d in header:
            return d
    return "whitespace"


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _number(cell: str, name: str, line: int, col: str) -> float:
    where = f"{name}: row {line}, column {col!r}"
    if cell == "":
        raise ValueError(f"{where} is empty; fill it in or delete the row")
    try:
        return float(cell)
    except ValueError:
        pass
    hint = "give a plain number such as 1.25e3"
    if "," in cell and _is_number(cell.replace(",", ".")):
        hint = "export with a decimal point, not a decimal comma"
    raise ValueError(f"{where}: {cell!r} is not a number; {hint}")


def parse_frf_text(text: str, layout: FRFLayout = FRFLayout(), *, name: str = "<text>",
                   min_points: int = 1) -> FRFData:
    """Parse CSV text into :class:`FRFData` (see :func:`read_frf`); ``name`` labels the errors."""
    lines = text.splitlines()
    rows = [(i + 1, ln) for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")]
    if not rows:
        raise ValueError(f"{name}: no header row and no data (only blank or '#' comment lines); "
                         "expected a header row such as 'freq_hz,re,im' and one row per frequency")
    header_line, header_text = rows[0]
    delim = layout.delimiter or _guess_delimiter(header_text)
    header = _split(header_text, delim)
    if all(_is_number(c) for c in header if c):
        raise ValueError(
            f"{name}: row {header_line} looks like data, not a header; add a header row such as "
            f"'freq_hz,re,im', or {_FLAG_HINT}"
        )
    keys = [c.strip().lower() for c in header]
    seen = {}
    for j, k in enumerate(keys):
        if k in seen and k:
            raise ValueError(f"{name}: row {header_line}: the header names column {header[j]!r} twice "
                             f"(columns {seen[k] + 1} and {j + 1}); rename one")
        seen[k] = j
    roles = layout.roles()
    index = {}
    for field, col in roles.items():
        j = seen.get(col.strip().lower())
        if j is None:
            found = ", ".join(repr(c) for c in header)
            raise ValueError(f"{name}: no column {col!r} (columns found: {found}); {_FLAG_HINT}")
        index[field] = j
    data_rows = rows[1:]
    if not data_rows:
        raise ValueError(f"{name}: the header (row {header_line}) is followed by no data rows")
    values = {field: np.empty(len(data_rows)) for field in roles}
    line_of = np.empty(len(data_rows), dtype=int)
    for r, (line, text_row) in enumerate(data_rows):
        cells = _split(text_row, delim)
        extra = [c for c in cells[len(header):] if c]
        if len(cells) < len(header) or extra:
            raise ValueError(f"{name}: row {line} has {len(cells)} cells but the header (row {header_line}) "
                             f"has {len(header)} columns; check the delimiter and the row")
        line_of[r] = line
        for field, j in index.items():
            values[field][r] = _number(cells[j], name, line, header[j])
    try:
        if layout.polar:
            data = FRFData.from_mag_phase(values["freq_hz"], values["magnitude"], values["phase"],
                                          magnitude_unit=layout.mag_unit, phase_unit=layout.phase_unit)
        else:
            data = FRFData.from_re_im(values["freq_hz"], values["re"], values["im"])
    except FRFDataError as exc:
        # "response" is the complex value built from two columns; name the first of them.
        col = header[index[exc.field] if exc.field in index else index["magnitude" if layout.polar else "re"]]
        where = f"row {line_of[exc.index]}, column {col!r}" if exc.index is not None else f"column {col!r}"
        raise ValueError(f"{name}: {where}: {exc.problem}; {exc.fix}") from None
    if data.n_points < min_points:
        n = data.n_points
        raise ValueError(
            f"{name}: {n} data row{'s' if n != 1 else ''}, fewer than the {min_points} parameters of the fit; "
            f"measure at least {min_points} frequencies (for useful error bars: dozens, dense around the resonance)"
        )
    return data


#: Largest FRF file read (bytes): a network analyser's export is kilobytes; 64 MiB
#: holds about a million rows and stops a wrong path (a disk image) early.
MAX_FRF_BYTES = 64 * 2**20


def read_bounded(path: Path, limit: int, *, what: str = "file") -> bytes:
    """The bytes of the regular file ``path``, refusing devices, FIFOs and files above ``limit`` bytes.

    The file is opened non-blocking (a FIFO must not hang the open), checked
    with ``fstat`` on the opened descriptor (no race with a swapped path) and
    read at most ``limit + 1`` bytes.
    """
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise IsADirectoryError(f"the {what} {str(path)!r} is a directory; give a CSV file")
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(f"the {what} {str(path)!r} is not a regular file (a device, FIFO or socket); "
                             "give a CSV file")
        if st.st_size > limit:
            raise ValueError(f"the {what} {str(path)!r} has {st.st_size} bytes, more than the limit of "
                             f"{limit} bytes ({limit // 2**20} MiB); give a smaller file")
        with os.fdopen(fd, "rb", closefd=True) as f:
            fd = -1
            raw = f.read(limit + 1)
    finally:
        if fd >= 0:
            os.close(fd)
    if len(raw) > limit:  # grew while we read it
        raise ValueError(f"the {what} {str(path)!r} is larger than the limit of {limit} bytes")
    return raw


def read_frf(path: str | os.PathLike, layout: FRFLayout = FRFLayout(), *, min_points: int = 1) -> FRFData:
    """Read a measured FRF from a CSV file with a header row.

    Parameters
    ----------
    path : path-like
        The CSV file.
    layout : FRFLayout
        Column names and units; the default reads ``freq_hz,re,im``.
    min_points : int
        Fewest data rows accepted (the number of fit parameters: 4 for eq. 4,
        5 for eq. 3).

    Returns
    -------
    FRFData

    Raises
    ------
    FileNotFoundError, IsADirectoryError, PermissionError
        The file cannot be opened.
    ValueError
        Not a regular file (a device such as ``/dev/zero``, a FIFO, a
        socket), or larger than :data:`MAX_FRF_BYTES`.
    ValueError
        Naming the file, the row (line number, header counted) and the
        column: an empty, binary or header-less file; missing columns (the
        columns found are listed); non-numeric, empty, NaN or infinite cells;
        zero, negative, unsorted or duplicate frequencies; a negative linear
        magnitude; fewer rows than ``min_points``.
    """
    p = Path(path)
    raw = read_bounded(p, MAX_FRF_BYTES, what="FRF file")
    return parse_frf_text(_decode(raw, str(p)), layout, name=str(p), min_points=min_points)
