"""The figures of one closed loop or a batch (:class:`LoopMetrics`), as :meth:`model.ClosedLoop.metrics` gives them."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from ._checks import json_safe
from .margins import Margins

__all__ = ["LoopMetrics"]


@dataclass(frozen=True)
class LoopMetrics:
    """Closed-loop figures of one loop or a batch (fields are scalars or ``(n,)`` arrays).

    Every figure comes with the verdict ``stable`` taken from the closed-loop
    poles; margins and damping are NaN where ``stable`` is False.

    Attributes
    ----------
    sign : feedback sign used (``q = r + sign K v2``).
    stable : all closed-loop poles strictly in the left half plane.
    max_real_pole : largest real part of the closed-loop poles (rad/s).
    damping_ratio : damping ratio of the least-damped closed-loop pole.
    damping_db : resonant-peak reduction of the tip displacement (Fig. 4),
        ``20 log10(max|G_dq| / max|T_d|)`` with both maxima over the
        resonance band of :mod:`model.damping` (defined from the poles).
    damping_v2_db : the same for the sensor voltage (what Fig. 8 shows).
    peak_open_hz, peak_closed_hz : frequencies of the open-loop resonant peak
        and of the closed-loop all-frequency peak of the tip (the latter is
        where ``peak_gain_change_db`` is decided; 0 for the paper design).
    peak_gain_change_db : the all-frequency ratio of the tip,
        ``20 log10(max_w|G_dq| / max_w|T_d|)`` (not a damping: for the paper
        design the closed-loop maximum is the static gain rise at DC).
    dc_gain_change_db : ``20 log10 |T_d(0) / G_dq(0)|``.
    controller_effort : ``max |K S|`` (C/V), charge per volt of sensor noise;
        None when not computed.
    margins : :class:`~model.margins.Margins`.
    """

    sign: int
    stable: Any
    max_real_pole: Any
    damping_ratio: Any
    damping_db: Any
    damping_v2_db: Any
    peak_open_hz: Any
    peak_closed_hz: Any
    dc_gain_change_db: Any
    peak_gain_change_db: Any
    controller_effort: Any
    margins: Margins

    def to_dict(self) -> dict:
        """JSON-safe dict of every figure and margin (inf as ``"inf"``, NaN as None: for the JSON writers)."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "margins"}
        out.update({f.name: getattr(self.margins, f.name) for f in fields(self.margins)})
        return json_safe(out)

    # i10: pandas and notebooks take the results as they are
    def _columns(self) -> dict:
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "margins"}
        out.update({f.name: getattr(self.margins, f.name) for f in fields(self.margins)})
        return out

    def to_frame(self):
        """The figures as a ``pandas.DataFrame``, one row per tube of the batch.

        Returns
        -------
        pandas.DataFrame
            ``stable`` is bool, ``sign`` and the crossover counts int, every
            other column float (inf and NaN stay numbers; a figure not
            computed is NaN), so ``df.median()`` works on every numeric column.
            Figures with several values per tube (every crossover) are left
            out; they stay on the object.
        """
        import pandas as pd

        cols = self._columns()
        batched = np.ndim(self.stable) == 1
        n = np.size(self.stable)
        data = {}
        for name, v in cols.items():
            if v is not None and np.ndim(v) > int(batched):
                continue  # per-crossover lists (one row of several values per tube) stay on the object
            arr = np.broadcast_to(np.asarray(np.nan if v is None else v), (n,))
            kind = bool if name == "stable" else int if name == "sign" or name.startswith("n_") else float
            data[name] = arr.astype(kind)
        return pd.DataFrame(data)

    def __repr__(self) -> str:
        df = self.to_frame()
        head = f"LoopMetrics(sign={self.sign:+d}, "
        if len(df) == 1:
            row = df.iloc[0]
            lines = [head + f"stable={bool(row['stable'])})"]
            keys = [c for c in df.columns if c not in ("sign", "stable")]
            fmt = [f"{k}={float(row[k]):.6g}" for k in keys]
        else:
            lines = [head + f"{len(df)} tubes, {int(df['stable'].sum())} stable)"]
            med = df.drop(columns=["sign", "stable"]).median()
            fmt = [f"{k}={float(v):.6g}" for k, v in med.items()]
            lines[0] += " medians:"
        lines += ["  " + ", ".join(fmt[i:i + 4]) for i in range(0, len(fmt), 4)]
        return "\n".join(lines)
