"""Validation shared by every frozen dataclass of pmbc.

All checks raise ``ValueError`` (or its subclass :class:`ConfigError`) with a
message naming the field, the offending value and the allowed range, so that a
user never sees a traceback from deep inside numpy.
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

__all__ = [
    "ConfigError",
    "check_real",
    "check_int",
    "check_bool",
    "check_choice",
    "check_name",
    "NAME_PATTERN",
    "common_batch",
    "check_keys",
    "config_call",
    "json_safe",
]


class ConfigError(ValueError):
    """A configuration value or key is wrong.

    ``key`` is the dotted path of the offending entry (``"uncertainty.gain.low"``),
    so that front ends can point at it; the message is one readable line.
    """

    def __init__(self, message: str, key: str | None = None):
        super().__init__(message)
        self.key = key


def _range_text(lo, hi, lo_open, hi_open) -> str:
    if lo is None and hi is None:
        return "a finite real number"
    if hi is None:
        return f"{'>' if lo_open else '>='} {lo:g}"
    if lo is None:
        return f"{'<' if hi_open else '<='} {hi:g}"
    return f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"


def check_real(
    name: str,
    value: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = True,
    hi_open: bool = False,
    allow_array: bool = False,
) -> float | np.ndarray:
    """Return ``value`` as a float (or a 1-D float array) after validation.

    Parameters
    ----------
    name : str
        Field name used in the error message.
    value : float or array_like
        The value to check. NaN and infinities are always rejected.
    lo, hi : float, optional
        Bounds of the allowed range; ``lo_open``/``hi_open`` make them strict.
    allow_array : bool
        Accept a 1-D array (one entry per Monte-Carlo sample).

    Raises
    ------
    ValueError
        Naming ``name``, the offending value (and index) and the allowed range.
    """
    allowed = _range_text(lo, hi, lo_open, hi_open)
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be a real number {allowed}, got the boolean {value!r}")
    if isinstance(value, (int, float, np.integer, np.floating)):
        arr = None
        v = float(value)
        vals = [v]
    else:
        if not allow_array:
            raise ValueError(
                f"{name} must be a single real number {allowed}, got {type(value).__name__}"
            )
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(
                f"{name} must be a real number or a 1-D array of them, got {type(value).__name__}"
            ) from None
        if arr.ndim == 0:
            return check_real(name, float(arr), lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open)
        if arr.ndim != 1:
            raise ValueError(
                f"{name} must be a scalar or a 1-D array (one entry per sample), "
                f"got an array of shape {arr.shape}; flatten it with .ravel()"
            )
        if arr.size == 0:
            raise ValueError(f"{name} is an empty array; give at least one sample")
        vals = arr
    bad = ~np.isfinite(vals)
    if lo is not None:
        bad |= (np.asarray(vals) <= lo) if lo_open else (np.asarray(vals) < lo)
    if hi is not None:
        bad |= (np.asarray(vals) >= hi) if hi_open else (np.asarray(vals) > hi)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        where = f"[{i}]" if arr is not None else ""
        raise ValueError(f"{name}{where} = {float(np.asarray(vals)[i])!r} is not allowed; it must be {allowed}")
    if arr is None:
        return v
    arr = arr.copy()
    arr.setflags(write=False)
    return arr


def check_int(name: str, value: Any, *, lo: int | None = None, hi: int | None = None) -> int:
    """Return ``value`` as an int within ``[lo, hi]`` or raise ``ValueError``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    v = int(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        rng = f">= {lo}" if hi is None else (f"<= {hi}" if lo is None else f"in [{lo}, {hi}]")
        raise ValueError(f"{name} = {v} is not allowed; it must be an integer {rng}")
    return v


def check_bool(name: str, value: Any) -> bool:
    """Return ``value`` if it is a boolean, else raise ``ValueError``."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be true or false, got {value!r}")
    return bool(value)


def check_choice(name: str, value: Any, choices: Iterable[Any]) -> Any:
    """Return ``value`` if it is one of ``choices``, else raise with a suggestion."""
    choices = list(choices)
    if value in choices:
        return value
    hint = ""
    if isinstance(value, str):
        close = difflib.get_close_matches(value, [str(c) for c in choices], n=1)
        if close:
            hint = f" (did you mean {close[0]!r}?)"
    shown = value.item() if isinstance(value, np.generic) else value  # 2, not numpy 2's np.int64(2)
    raise ValueError(
        f"{name} = {shown!r} is not one of {', '.join(repr(c) for c in choices)}{hint}"
    )


#: A name that becomes a file or folder name (design, study, method): letters,
#: digits, ``_``, ``.``, ``-``; 1-64 characters; no leading dot or hyphen (so
#: never ``.``, ``..``, a hidden file or a command-line flag).
NAME_PATTERN = r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}"
_NAME = re.compile(NAME_PATTERN)


def check_name(name: str, value: Any) -> str:
    """Return ``value`` if it is a safe file/folder name (:data:`NAME_PATTERN`), else ValueError.

    A name is data, never a path or markup: ``../x``, ``/abs``, ``.``, a
    newline or ``$...$`` are refused with the pattern in the message.
    """
    if not isinstance(value, str) or _NAME.fullmatch(value) is None:
        raise ValueError(f"{name} = {value!r} is not a valid name: use 1-64 letters, digits, '_', '.' or '-', "
                         f"not starting with '.' or '-' (pattern {NAME_PATTERN})")
    return value


def common_batch(**arrays: Any) -> int | None:
    """Check that every array-valued field has the same length.

    Returns the common length, or ``None`` when every field is a scalar.
    """
    n = None
    first = None
    for name, v in arrays.items():
        if isinstance(v, np.ndarray) and v.ndim == 1:
            if n is None:
                n, first = v.size, name
            elif v.size != n:
                raise ValueError(
                    f"{name} has {v.size} samples but {first} has {n}; "
                    "every per-sample array must have the same length"
                )
    return n


def check_keys(section: str, given: Mapping[str, Any], allowed: Iterable[str]) -> None:
    """Reject unknown keys of a configuration table with a did-you-mean hint.

    Parameters
    ----------
    section : str
        Dotted name of the table (e.g. ``"tuning.spec"``), used in the
        message and the error's ``key``; empty for the top level.
    given : Mapping
        The table as read from the configuration file.
    allowed : iterable of str
        The keys the table may have.

    Raises
    ------
    ConfigError
        For the first unknown key, naming its dotted path.
    """
    if not isinstance(given, Mapping):
        raise ConfigError(
            f"[{section}] must be a table of key = value pairs, got {type(given).__name__}",
            key=section,
        )
    allowed = list(allowed)
    for key in given:
        if key not in allowed:
            close = difflib.get_close_matches(str(key), allowed, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else f"; allowed keys: {', '.join(allowed)}"
            path = f"{section}.{key}" if section else str(key)
            raise ConfigError(f"unknown key {path!r}{hint}", key=path)


def config_call(section: str, fn, *args, **kwargs):
    """Call a validating constructor for the table ``section`` of a configuration.

    Every validation error of pmbc starts with the field's name (``"g = -1 is
    not allowed ..."``), so a ``ValueError``/``TypeError`` becomes a
    :class:`ConfigError` whose key is ``section.field`` -- which lets front
    ends point at the line of the offending key.
    """
    try:
        return fn(*args, **kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as exc:
        msg = str(exc)
        m = re.match(r"([A-Za-z_]\w*)", msg)
        sub = m.group(1) if m else None
        last = section.rsplit(".", 1)[-1] if section else None
        key = f"{section}.{sub}" if section and sub and sub != last else (section or sub)
        raise ConfigError(f"[{section}] {msg}" if section else msg, key=key) from None


def json_safe(value: Any) -> Any:
    """Convert numpy scalars/arrays, tuples and non-finite floats to JSON values.

    NaN becomes ``None``; +-inf become the strings ``"inf"`` / ``"-inf"`` (an
    infinite margin is a meaningful result, not a missing one).
    """
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        if np.iscomplexobj(value):
            return [[json_safe(float(z.real)), json_safe(float(z.imag))] for z in value.ravel()]
        return json_safe(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if math.isnan(v):
            return None
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return v
    if isinstance(value, complex):
        return [json_safe(value.real), json_safe(value.imag)]
    return value
