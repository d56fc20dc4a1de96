"""Reading a sweep's sample table in passes over its parts, in bounded memory (for the summary).

A stored table is a list of Parquet chunk files; the summary never holds it.
:class:`_Table` keeps one byte per row (each method's status code, plus the
"every method ok" flag per sample) and reads the figure columns in passes:
a pass opens every part once, reads the columns its collectors need, hands
each collector the part, and drops the part. A collector keeps only what its
statistic needs (the selected values of one figure of one method, a paired
difference, a running extreme), so what a pass holds is the sum of its
collectors' buffers; :meth:`_Table.passes` packs collectors into passes under a
byte budget (at least one collector per pass); passes are independent, so a
stored table's passes may run in several processes.
"""

from __future__ import annotations

import concurrent.futures

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from .evaluate import LOOP_COLUMNS, MULTILOOP_COLUMNS, STATUS_OK, STATUS_UNSTABLE, TRACKING_COLUMNS
from .uncertainty import PARAMETERS, Uncertainty

__all__ = ["FIGURES"]

#: Figures summarised per method (quantiles); each method reports those it has.
FIGURES = LOOP_COLUMNS + TRACKING_COLUMNS + MULTILOOP_COLUMNS


#: Samples of one part of a pass at most when consecutive chunk files are merged (:meth:`_Table._runs`):
#: eight default chunks; a part of ``c`` columns holds ``8 c`` bytes per row, two parts at a time.
_RUN_SAMPLES = 16384


class _Table:
    """Bounded-memory access to a sample table: status codes at once, figure columns in passes.

    The table is read part by part: one Parquet chunk file at a time for a
    stored run (a :class:`SweepRun` with a store, or a :class:`RunStore`),
    the whole table for an in-memory run or a DataFrame. Within each method,
    rows are in sample order (chunk files are sample major; a DataFrame is
    sorted), so the same position in two methods' sample order is the same
    tube. ``ranges[p]``: ``(count, min, max)`` of the finite values of each
    parameter in ``parameters`` (first method's rows), read in the same first
    pass as the status.
    """

    def __init__(self, data, methods: tuple, parameters: tuple = ()):
        self._data = data
        self.methods = tuple(methods)
        store = getattr(data, "store", None) if not hasattr(data, "read_arrow") else data
        self._files = list(store.chunk_files()) if store is not None else None
        if self._files is not None and not self._files:
            raise FileNotFoundError(f"the sweep in {str(store.path)!r} has no finished chunks")
        self._sizes: list[int] = []  # rows per method in each part
        self._parts = []  # per part: per-method row indices (a slice for a chunk file)
        status_parts = {m: [] for m in self.methods}
        self.failures = {m: {} for m in self.methods}
        self.n_samples = 0
        lows = {p: [] for p in parameters}
        wanted = ("sample", "method", "status") + tuple(parameters)
        for k, cols in enumerate(self._read_ahead([[k] for k in range(self._n_parts())], wanted)):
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
            # a chunk file's samples are strictly increasing (checked above): all distinct
            self.n_samples += 0 if ref is None else (ref.size if strided else int(np.unique(ref).size))
            st_names, st_code = _categories(cols["status"])
            kind = np.array([0 if n == STATUS_OK else 1 if n == STATUS_UNSTABLE else 2 for n in st_names],
                            dtype=np.int8)
            for j, m in enumerate(self.methods):
                c = st_code[idx[j]]
                status_parts[m].append(kind[c])
                for f, cnt in zip(*np.unique(c[kind[c] == 2], return_counts=True)):
                    self.failures[m][st_names[f]] = self.failures[m].get(st_names[f], 0) + int(cnt)
            for p in parameters:
                v = _numeric(cols[p])[idx[0]] if idx else np.zeros(0)
                fin = v[np.isfinite(v)]
                lows[p].append((fin.size, fin.min() if fin.size else None, fin.max() if fin.size else None))
            self._parts.append(idx)
            self._sizes.append(int(ref.size) if ref is not None else 0)
        self._starts = np.concatenate([[0], np.cumsum(self._sizes)]).astype(int)
        #: per method: 0 ok, 1 unstable, 2 failed (int8, in sample order); one method at a time so that
        #: the parts and the whole are never both held for every method
        self.status = {}
        for m in self.methods:
            self.status[m] = np.concatenate(status_parts.pop(m)) if self._sizes else np.zeros(0, np.int8)
        #: per sample: every method ok (the jointly stable set)
        self.jointly = np.logical_and.reduce([self.status[m] == 0 for m in self.methods])
        self.n_rows = int(sum(v.size for v in self.status.values()))
        self.ranges = {}
        for p, parts in lows.items():
            found = [(lo, hi) for n, lo, hi in parts if n]
            self.ranges[p] = (sum(n for n, _, _ in parts), min(lo for lo, _ in found) if found else None,
                              max(hi for _, hi in found) if found else None)

    def _n_parts(self) -> int:
        return len(self._files) if self._files is not None else 1

    def _read(self, k: int, columns) -> dict:
        cols = list(dict.fromkeys(columns))
        if self._files is not None:
            # one file handle per read, no pre-buffering, no thread pool: the cheapest read of a few
            # columns of a small file (measured: about half the time of pq.read_table)
            with pq.ParquetFile(self._files[k], pre_buffer=False) as f:
                t = f.read(columns=cols, use_threads=False)
            return {c: t.column(c) for c in cols}
        d = self._data
        if hasattr(d, "arrow"):  # SweepRun in memory
            t = d.arrow(cols)
            return {c: t.column(c) for c in cols}
        return {c: d[c] for c in cols}  # pandas DataFrame

    @property
    def stored(self) -> bool:
        """Whether the table is a list of chunk files (so a pass can run in another process)."""
        return self._files is not None

    def __getstate__(self) -> dict:
        # a stored table travels to a worker without its source object (the files are what a pass reads)
        state = dict(self.__dict__)
        if self._files is not None:
            state["_data"] = None
        return state

    @staticmethod
    def passes(collectors: list, budget: int) -> list[list]:
        """``collectors`` packed into passes of at most ``budget`` bytes of buffers, in order.

        Consecutive collectors share a pass while their ``nbytes`` add up to
        at most ``budget`` (a collector larger than the budget has a pass of its own).
        """
        groups: list[list] = []
        size = 0
        for c in collectors:
            if groups and groups[-1] and size + c.nbytes <= budget:
                groups[-1].append(c)
                size += c.nbytes
            else:
                groups.append([c])
                size = c.nbytes
        return groups

    def _runs(self) -> list[list[int]]:
        """The non-empty parts in order, consecutive chunk files merged up to :data:`_RUN_SAMPLES` samples.

        A collector's work per part is a dozen numpy calls whatever the
        part's size; on one chunk file (2048 samples) their fixed cost was
        most of the summary. Chunk files are sample major with the methods
        in table order, so their concatenation is too (the same per-method
        slices apply) and a merged run is read as one part.
        """
        runs: list[list[int]] = []
        size = 0
        for k in range(self._n_parts()):
            if not self._sizes[k]:
                continue
            strided = isinstance(self._parts[k][0], slice) if self._parts[k] else False
            if (runs and strided and runs[-1][-1] == k - 1 and isinstance(self._parts[runs[-1][0]][0], slice)
                    and size + self._sizes[k] <= _RUN_SAMPLES):
                runs[-1].append(k)
                size += self._sizes[k]
            else:
                runs.append([k])
                size = self._sizes[k]
        return runs

    def _read_run(self, run: list[int], columns) -> dict:
        if len(run) == 1:
            return self._read(run[0], columns)
        # per column the files' arrays, one each (a file's row groups combined): :meth:`_Part.values`
        # takes each method's slice of each file, so a slice never spans two files
        tables = [self._read(k, columns) for k in run]
        return {c: [t[c].combine_chunks() if isinstance(t[c], pa.ChunkedArray) else t[c] for t in tables]
                for c in tables[0]}

    def _read_ahead(self, runs: list[list[int]], columns):
        """Yield the columns of each run of parts in turn, the next one read in a thread meanwhile.

        Arrow decodes without the GIL, so reading and the caller's work on
        the run before overlap (two runs held at most).
        """
        with concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="pmbc-summary-read") as pool:
            ahead = pool.submit(self._read_run, runs[0], columns) if runs else None
            for i in range(len(runs)):
                cols = ahead.result()
                ahead = pool.submit(self._read_run, runs[i + 1], columns) if i + 1 < len(runs) else None
                yield cols
                del cols

    def _pass(self, batch: list, finish) -> None:
        columns = [c for col in batch for c in col.columns]
        runs = self._runs()
        for run, cols in zip(runs, self._read_ahead(runs, columns)):
            part = _Part(self, run, cols)
            for c in batch:
                c.add(part)
            del part, cols
        for c in batch:
            finish(c)
            c.release()

    def rows(self, wanted: list[tuple[str, int]]) -> list[dict]:
        """Full table rows at (method, position-in-method) pairs (for the worst samples)."""
        if not wanted:
            return []
        starts = self._starts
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


class _Part:
    """One part of the table during a pass: each method's values of the pass's columns, in sample order.

    ``start:stop`` is the part's slice of every method's sample order (of
    :attr:`_Table.status` and :attr:`_Table.jointly`).
    """

    def __init__(self, table: _Table, run: list[int], cols: dict):
        self._table, self._cols = table, cols
        self.start, self.stop = int(table._starts[run[0]]), int(table._starts[run[-1] + 1])
        # per method: its rows of the part (the same slices for a run of merged chunk files)
        self._rows = table._parts[run[0]]
        self._cache: dict = {}

    def values(self, column: str, method: str) -> np.ndarray:
        """Float values of ``column`` for ``method``'s rows of this part (sample order)."""
        key = (column, method)
        if key not in self._cache:
            rows = self._rows[self._table.methods.index(method)]
            col = self._cols[column]
            if isinstance(col, list):  # a run of chunk files: each file's rows of the method, joined
                self._cache[key] = np.concatenate([_numeric(a)[rows] for a in col])
            else:
                if column not in self._cache:
                    self._cache[column] = _numeric(col)
                self._cache[key] = self._cache[column][rows]
        return self._cache[key]

    def status(self, method: str) -> np.ndarray:
        """Status codes (0 ok, 1 unstable, 2 failed) of ``method`` in this part."""
        return self._table.status[method][self.start:self.stop]

    @property
    def jointly(self) -> np.ndarray:
        """Whether every method is ok, per sample of this part."""
        return self._table.jointly[self.start:self.stop]

    def bins(self, parameter: str, edges: np.ndarray) -> np.ndarray:
        """Bin index of each sample's ``parameter`` value (``len(edges) - 1`` if not finite)."""
        key = ("bins", parameter)
        if key not in self._cache:
            v = self.values(parameter, self._table.methods[0])  # the same tube in every method
            n_bins = len(edges) - 1
            b = np.clip(np.searchsorted(edges, v, side="right") - 1, 0, n_bins - 1).astype(np.int16)
            b[~np.isfinite(v)] = n_bins  # an extra bin, dropped by the statistics
            self._cache[key] = b
        return self._cache[key]


class _Gather:
    """Collector: the values of one figure of one method over its ``ok`` samples, NaN dropped, in sample order.

    Besides the values: which of them are jointly stable (every method
    ``ok``: ``joint``, one byte each, so that the jointly stable subset is
    taken from them instead of gathered apart), room for ``extra`` more
    values after them (the summary's ``+inf`` for unstable loops), the worst
    sample (``worst="min"`` or ``"max"``; ``pos`` is its position in the
    method's sample order, the first one on ties, as ``numpy.argmin``) and,
    per parameter of ``bins`` (name -> edges), each kept value's bin and per
    bin the counts of all, evaluated and unstable samples and of the ``ok``
    samples whose value is NaN.
    """

    def __init__(self, table: _Table, column: str, method: str, *, extra: int = 0, worst: str | None = None,
                 bins: dict | None = None):
        self.column, self.method, self.worst = column, method, worst
        self.bins = dict(bins or {})
        self.columns = (column,) + tuple(self.bins)
        n = int(np.count_nonzero(table.status[method] == 0))
        self.extra = int(extra)
        self._n, self._cap = n, n + self.extra
        n_bins = max((len(e) - 1 for e in self.bins.values()), default=0)
        self._code = np.uint8 if n_bins < 255 else np.int16
        self.nbytes = 8 * self._cap + n + np.dtype(self._code).itemsize * n * len(self.bins)
        self._buf = None
        self.joint = np.zeros(0, bool)
        self.codes = {p: np.zeros(0, self._code) for p in self.bins}
        self.counts = {p: np.zeros((4, len(e) - 1), np.int64) for p, e in self.bins.items()}
        self.k = 0
        self.best = self.pos = None

    def add(self, part: _Part) -> None:
        """Gather this part's values (the buffers are allocated at the first part of the pass)."""
        if self._buf is None:
            self._buf = np.empty(self._cap)
            self.joint = np.empty(self._n, bool)
            self.codes = {p: np.empty(self._n, self._code) for p in self.bins}
        v, s = part.values(self.column, self.method), part.status(self.method)
        ok, nan = s == 0, np.isnan(v)
        keep = ok & ~nan
        x = v[keep]
        self._buf[self.k:self.k + x.size] = x
        self.joint[self.k:self.k + x.size] = part.jointly[keep]
        if self.bins:
            cls = 2 * s.astype(np.intp) + nan  # (status, value is NaN) of each row: one count per bin and class
        for p, edges in self.bins.items():
            b, n_bins = part.bins(p, edges), len(edges) - 1
            self.codes[p][self.k:self.k + x.size] = b[keep]
            n = np.bincount(6 * b.astype(np.intp) + cls, minlength=6 * (n_bins + 1)).reshape(n_bins + 1, 6)[:n_bins]
            # rows: all, evaluated (ok or unstable), unstable, ok with a NaN value
            self.counts[p] += np.stack([n.sum(axis=1), n[:, :4].sum(axis=1), n[:, 2:4].sum(axis=1), n[:, 1]])
        if self.worst is not None and v.size:
            fill = np.inf if self.worst == "min" else -np.inf
            masked = np.where(keep, v, fill)
            j = int(np.argmin(masked) if self.worst == "min" else np.argmax(masked))
            if self.best is None or (masked[j] < self.best if self.worst == "min" else masked[j] > self.best):
                self.best, self.pos = masked[j], part.start + j
        self.k += x.size

    @property
    def values(self) -> np.ndarray:
        """The gathered values (a view of the buffer: the statistics may reorder it in place)."""
        return self._buf[:self.k] if self._buf is not None else np.zeros(0)

    @property
    def buffer(self) -> np.ndarray:
        """The gathered values followed by the ``extra`` free places."""
        return self._buf[:self.k + self.extra] if self._buf is not None else np.zeros(self.extra)

    @property
    def jointly(self) -> np.ndarray:
        """The gathered values of the jointly stable samples (a copy, in sample order)."""
        return self._buf[:self.k][self.joint[:self.k]] if self._buf is not None else np.zeros(0)

    def release(self) -> None:
        """Drop the buffers (the counts and the worst sample stay)."""
        self._buf = self.joint = self.codes = None


class _Diff:
    """Collector: per-sample differences ``a - b`` of one figure where both methods are ``ok`` (NaN dropped).

    ``ties`` holds, per constant difference, how many samples take it over
    the "all" sample set: ``0`` where both loops are unstable, ``+inf`` where
    only ``a``'s is, ``-inf`` where only ``b``'s is (the buffer has room for
    them after the gathered values).
    """

    def __init__(self, table: _Table, column: str, a: str, b: str):
        self.column, self.a, self.b = column, a, b
        self.columns = (column,)
        sa, sb = table.status[a], table.status[b]
        n = int(np.count_nonzero((sa == 0) & (sb == 0)))
        self.ties = {0.0: int(np.count_nonzero((sa == 1) & (sb == 1))),
                     np.inf: int(np.count_nonzero((sa == 1) & (sb == 0))),
                     -np.inf: int(np.count_nonzero((sa == 0) & (sb == 1)))}
        self._cap = n + sum(self.ties.values())
        self.nbytes = 8 * self._cap
        self._buf = None
        self.k = 0

    def add(self, part: _Part) -> None:
        """Gather this part's differences."""
        if self._buf is None:
            self._buf = np.empty(self._cap)
        both = (part.status(self.a) == 0) & (part.status(self.b) == 0)
        with np.errstate(invalid="ignore"):
            d = part.values(self.column, self.a)[both] - part.values(self.column, self.b)[both]
        d = d[~np.isnan(d)]
        self._buf[self.k:self.k + d.size] = d
        self.k += d.size

    @property
    def buffer(self) -> np.ndarray:
        """The whole buffer: the gathered differences, then room for the ties."""
        return self._buf if self._buf is not None else np.zeros(self._cap)

    def release(self) -> None:
        """Drop the buffer."""
        self._buf = None


class _MostUnstable:
    """Collector: the first sample of the largest ``max_real_pole`` among ``method``'s unstable samples."""

    columns = ("max_real_pole",)
    nbytes = 0

    def __init__(self, method: str):
        self.method = method
        self.best = self.pos = None

    def add(self, part: _Part) -> None:
        """Keep the running maximum (strictly larger wins, so the first one stays)."""
        w = np.where(part.status(self.method) == 1, part.values("max_real_pole", self.method), np.nan)
        if np.isnan(w).all():
            return
        j = int(np.nanargmax(w))
        if self.best is None or w[j] > self.best:
            self.best, self.pos = w[j], part.start + j

    def release(self) -> None:
        """Nothing to drop."""


def _bin_specs(tab: _Table, names: tuple, source, n_bins: int) -> dict:
    """``{parameter: (edges, scale)}`` of every binned parameter (its finite values not all equal)."""
    out = {}
    for p in names:
        n, lo, hi = tab.ranges[p]
        if n == 0 or lo == hi:
            continue
        if isinstance(source, Uncertainty):
            out[p] = _bin_edges(lo, hi, getattr(source, p), n_bins)
        else:
            out[p] = (np.linspace(lo, hi, n_bins + 1), "linear")
    return out


def _bin_edges(lo_fin: float, hi_fin: float, dist, n_bins: int) -> tuple[np.ndarray, str]:
    """Bin edges over the distribution's support, widened to the finite sampled range ``lo_fin..hi_fin``."""
    lo, hi = dist.support
    lo, hi = min(lo, float(lo_fin)), max(hi, float(hi_fin))
    if dist.log_scale and lo > 0:
        return np.geomspace(lo, hi, n_bins + 1), "log"
    return np.linspace(lo, hi, n_bins + 1), "linear"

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
