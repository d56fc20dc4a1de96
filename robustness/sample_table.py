"""The sweep's sample table as Arrow: numpy columns in, numpy columns out."""

from __future__ import annotations

import numpy as np
import pyarrow as pa

__all__ = ["DICTIONARY_COLUMNS", "to_arrow", "arrow_to_columns"]


#: Dictionary-encoded string columns of the sample table (also its only Parquet dictionary pages).
DICTIONARY_COLUMNS = ("method", "status", "inverse")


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
            arr = pa.DictionaryArray.from_arrays(pa.array(v, pa.int8()), pa.array(list(methods), pa.string()))
        elif name in DICTIONARY_COLUMNS:
            arr = pa.array(list(v), pa.string()).dictionary_encode()
        else:
            arr = pa.array(v)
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
