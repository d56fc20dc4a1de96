"""Reading a sweep's sample table one figure column at a time, in bounded memory (for the summary)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from .evaluate import LOOP_COLUMNS, MULTILOOP_COLUMNS, STATUS_OK, STATUS_UNSTABLE, TRACKING_COLUMNS
from .uncertainty import PARAMETERS

__all__ = ["FIGURES"]

#: Figures summarised per method (quantiles); each method reports those it has.
FIGURES = LOOP_COLUMNS + TRACKING_COLUMNS + MULTILOOP_COLUMNS


class _Table:
    """Bounded-memory access to a sample table, one figure column at a time.

    The table is read part by part: one Parquet chunk file at a time for a
    stored run (a :class:`SweepRun` with a store, or a :class:`RunStore`),
    the whole table for an in-memory run or a DataFrame. What stays in memory
    for the whole summary is one byte per row (method and status codes) and,
    while a figure is processed, that figure's values split by method (eight
    bytes per row): never the whole table, never a Python string per row.
    Within each method, rows are in sample order (chunk files are sample
    major; a DataFrame is sorted), so the same position in two methods'
    arrays is the same tube.
    """

    def __init__(self, data, methods: tuple):
        self._data = data
        self.methods = tuple(methods)
        store = getattr(data, "store", None) if not hasattr(data, "read_arrow") else data
        self._files = list(store.chunk_files()) if store is not None else None
        if self._files is not None and not self._files:
            raise FileNotFoundError(f"the sweep in {str(store.path)!r} has no finished chunks")
        self._sizes: list[int] = []  # rows per method in each part
        self._parts = []  # per part: (per-method row indices, status codes per method, failure strings)
        status_parts = {m: [] for m in self.methods}
        self.failures = {m: {} for m in self.methods}
        self.n_samples = 0
        for k in range(self._n_parts()):
            cols = self._read(k, ("sample", "method", "status"))
            code = _codes(cols["method"], self.methods)
            sample = np.asarray(cols["sample"])
            n_m = len(self.methods)
            strided = (code.size % n_m == 0 and np.array_equal(code, np.tile(np.arange(n_m), code.size // n_m))
                       and np.all(np.diff(sample[::n_m]) > 0))
            idx = []
            ref = None
            for j, m in enumerate(self.methods):
                if strided:  # a chunk file: sample major, methods in table order (no index array kept)
                    rows = slice(j, None, n_m)
                else:
                    rows = np.flatnonzero(code == j)
                    rows = rows[np.argsort(sample[rows], kind="stable")]
                if ref is None:
                    ref = sample[rows]
                elif not np.array_equal(sample[rows], ref):
                    raise ValueError("the sample table does not hold every method for the same samples")
                idx.append(rows)
            self.n_samples += 0 if ref is None else int(np.unique(ref).size)
            st_names, st_code = _categories(cols["status"])
            kind = np.array([0 if n == STATUS_OK else 1 if n == STATUS_UNSTABLE else 2 for n in st_names],
                            dtype=np.int8)
            for j, m in enumerate(self.methods):
                c = st_code[idx[j]]
                status_parts[m].append(kind[c])
                for f, cnt in zip(*np.unique(c[kind[c] == 2], return_counts=True)):
                    self.failures[m][st_names[f]] = self.failures[m].get(st_names[f], 0) + int(cnt)
            self._parts.append(idx)
            self._sizes.append(int(ref.size) if ref is not None else 0)
        #: per method: 0 ok, 1 unstable, 2 failed (int8, in sample order)
        self.status = {m: np.concatenate(v) if v else np.zeros(0, np.int8) for m, v in status_parts.items()}
        self.n_rows = int(sum(v.size for v in self.status.values()))

    def _n_parts(self) -> int:
        return len(self._files) if self._files is not None else 1

    def _read(self, k: int, columns) -> dict:
        cols = list(columns)
        if self._files is not None:
            t = pq.read_table(self._files[k], columns=cols)
            return {c: t.column(c) for c in cols}
        d = self._data
        if hasattr(d, "arrow"):  # SweepRun in memory
            t = d.arrow(cols)
            return {c: t.column(c) for c in cols}
        return {c: d[c] for c in cols}  # pandas DataFrame

    def values(self, name: str, methods=None) -> dict[str, np.ndarray]:
        """Column ``name`` split by method (float arrays in sample order)."""
        methods = self.methods if methods is None else tuple(methods)
        out = {m: np.empty(sum(self._sizes)) for m in methods}
        pos = 0
        for k in range(self._n_parts()):
            v = _numeric(self._read(k, (name,))[name])
            for m in methods:
                out[m][pos:pos + self._sizes[k]] = v[self._parts[k][self.methods.index(m)]]
            pos += self._sizes[k]
            del v
        return out

    def rows(self, wanted: list[tuple[str, int]]) -> list[dict]:
        """Full table rows at (method, position-in-method) pairs (for the worst samples)."""
        if not wanted:
            return []
        sizes = np.array(self._sizes)
        starts = np.concatenate([[0], np.cumsum(sizes)])
        out: list[dict] = [{} for _ in wanted]
        cols = ("sample",) + PARAMETERS + ("stable", "max_real_pole") + FIGURES + ("status",)
        by_part: dict[int, list[int]] = {}
        for i, (_, pos) in enumerate(wanted):
            by_part.setdefault(int(np.searchsorted(starts, pos, side="right") - 1), []).append(i)
        for k, items in by_part.items():
            data = self._read(k, cols)
            for i in items:
                m, pos = wanted[i]
                r = int(np.arange(len(data["sample"]))[self._parts[k][self.methods.index(m)]][pos - starts[k]])
                for c in cols:
                    if c == "status":
                        names, code = _categories(data[c])
                        out[i][c] = str(names[code[r]])
                    else:
                        x = _numeric(data[c])[r]
                        out[i][c] = bool(x) if c == "stable" else x.item()
        return out


def _categories(col) -> tuple[list, np.ndarray]:
    """(names, codes) of a string column (Arrow dictionary, Arrow string, pandas or numpy)."""
    if isinstance(col, (pa.ChunkedArray, pa.Array)):
        arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
        if not pa.types.is_dictionary(arr.type):
            arr = arr.dictionary_encode()
        return [str(x) for x in arr.dictionary.to_pylist()], np.asarray(arr.indices.to_numpy(zero_copy_only=False))
    cat = pd.Categorical(np.asarray(col, dtype=object).astype(str) if not isinstance(
        getattr(col, "dtype", None), pd.CategoricalDtype) else col)
    return [str(x) for x in cat.categories], np.asarray(cat.codes)


def _codes(col, names: tuple) -> np.ndarray:
    """Index into ``names`` of every entry of a method column (-1 for other methods)."""
    cats, code = _categories(col)
    lut = np.array([names.index(c) if c in names else -1 for c in cats] + [-1], dtype=np.int16)
    return lut[np.where(code < 0, len(cats), code)]


def _numeric(col) -> np.ndarray:
    if isinstance(col, (pa.ChunkedArray, pa.Array)):
        return np.asarray(col.to_numpy() if isinstance(col, pa.ChunkedArray) else col.to_numpy(zero_copy_only=False))
    return np.asarray(col)
