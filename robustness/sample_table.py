"""The sweep's sample table as Arrow: numpy columns in, numpy columns out."""

from __future__ import annotations

import numpy as np
import pyarrow as pa

__all__ = ["DICTIONARY_COLUMNS", "to_arrow", "arrow_to_columns"]


#: Dictionary-encoded string columns of the sample table (also its only Parquet dictionary pages).
DICTIONARY_COLUMNS = ("method", "status", "inverse")


def _plain(v) -> pa.Array:
    """A numeric or boolean numpy column as an Arrow array (no nulls: NaN stays a value), zero-copy.

    ``pyarrow.array`` gives the same array (``tests/test_robustness_store.py``
    holds the Parquet bytes equal) but imports pandas on its first call,
    0.36 s and tens of MB in every sweep worker, which otherwise never loads
    it. Other dtypes go through ``pyarrow.array``.
    """
    v = np.ascontiguousarray(v)
    if v.ndim != 1 or v.dtype.kind not in "biuf":
        return pa.array(v)
    if v.dtype == np.bool_:  # Arrow booleans are bits, least significant first
        return pa.Array.from_buffers(pa.bool_(), v.size, [None, pa.py_buffer(np.packbits(v, bitorder="little"))])
    return pa.Array.from_buffers(pa.from_numpy_dtype(v.dtype), v.size, [None, pa.py_buffer(v)])


def _strings(words) -> pa.Array:
    """A short list of Python strings (a dictionary) as an Arrow string array, without importing pandas."""
    data = [w.encode("utf-8") for w in words]
    offsets = np.zeros(len(data) + 1, dtype=np.int32)
    np.cumsum([len(b) for b in data], out=offsets[1:])
    return pa.StringArray.from_buffers(len(data), pa.py_buffer(offsets), pa.py_buffer(b"".join(data)))


#: more distinct strings than this in a column: ``pyarrow.array(...).dictionary_encode()`` instead
_MAX_WORDS = 64


def _dictionary(values) -> pa.Array:
    """A column of Python strings, dictionary-encoded as ``pyarrow.array(values).dictionary_encode()`` is.

    The same array (words in order of first appearance, int32 codes) from a
    loop over the column's few distinct words, each a vectorised comparison;
    no loop over the rows and no pandas import. A column with anything but
    ``str`` (None: a null) or with many distinct words goes through
    ``pyarrow.array``.
    """
    values = np.asarray(values, dtype=object).ravel()
    words = list(dict.fromkeys(values.tolist()))
    if len(words) > _MAX_WORDS or not all(isinstance(w, str) for w in words):
        return pa.array(values.tolist(), pa.string()).dictionary_encode()
    codes = np.zeros(values.size, dtype=np.int32)
    for k, w in enumerate(words[1:], 1):
        codes[values == w] = k
    return pa.DictionaryArray.from_arrays(_plain(codes), _strings(words))


def to_arrow(columns: dict[str, np.ndarray], methods: tuple, metadata_: dict[str, str] | None = None) -> pa.Table:
    """Sample-table columns (``method`` as indices into ``methods``) as an Arrow table.

    ``method``, ``status`` and ``inverse`` are dictionary-encoded strings (pandas reads
    them as categoricals: a few bytes per row instead of a Python string).

    Parameters
    ----------
    columns : dict of str to ndarray
        The sample-table columns, all of one length; ``method`` holds
        indices into ``methods``, ``status`` strings.
    methods : tuple of str
        The method names the ``method`` indices refer to.
    metadata_ : dict of str to str, optional
        Key-value metadata of the table's schema (config hash, chunk index,
        sample range); values are stored as strings.

    Returns
    -------
    pyarrow.Table
    """
    arrays, names = [], []
    for name, v in columns.items():
        if name == "method":
            arr = pa.DictionaryArray.from_arrays(_plain(np.asarray(v, dtype=np.int8)), _strings(methods))
        elif name in DICTIONARY_COLUMNS:
            arr = _dictionary(v)
        else:
            arr = _plain(v)
        arrays.append(arr)
        names.append(name)
    table = pa.Table.from_arrays(arrays, names=names)
    if metadata_:
        table = table.replace_schema_metadata({k.encode(): str(v).encode() for k, v in metadata_.items()})
    return table


def arrow_to_columns(table: pa.Table) -> dict[str, np.ndarray]:
    """Arrow sample table -> dict of numpy arrays (``method``/``status`` as strings)."""
    out = {}
    for name in table.column_names:
        col = table.column(name)
        if pa.types.is_dictionary(col.type):
            out[name] = np.asarray(col.cast(pa.string()).to_numpy(zero_copy_only=False), dtype=object)
        else:
            out[name] = col.to_numpy()
    return out
