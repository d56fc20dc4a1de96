"""The measured frequency response: :class:`FRFData` and its validation errors."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .._checks import check_choice, check_real


class FRFDataError(ValueError):
    """Invalid FRF data, pointing at the offending entry.

    Attributes
    ----------
    field : str
        ``"freq_hz"``, ``"re"``, ``"im"``, ``"magnitude"``, ``"phase"``,
        ``"response"`` or ``"weights"``: the array that holds the bad value.
    index : int or None
        0-based row of the first bad value (None for whole-array problems).
    problem, fix : str
        What is wrong, and what to do about it. Front ends that know the file
        layout (``reports.frf_io``) rebuild the message from these with the
        file's row number and column name.
    """

    def __init__(self, field: str, index: int | None, problem: str, fix: str):
        self.field = field
        self.index = index
        self.problem = problem
        self.fix = fix
        where = f"{field} " if index is None else f"{field}[{index}] (row {index}): "
        super().__init__(f"{where}{problem}; {fix}")


def _as_1d(name: str, values: Any, dtype=float) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=dtype)
    except (TypeError, ValueError):
        raise FRFDataError(name, None, f"cannot be read as an array of {np.dtype(dtype).name} numbers",
                           "pass a 1-D sequence of numbers") from None
    if arr.ndim != 1:
        raise FRFDataError(name, None, f"must be a 1-D array, got shape {arr.shape}",
                           "pass one value per frequency (flatten with .ravel())")
    return arr


def _reject(name: str, arr: np.ndarray, bad: np.ndarray, problem: str, fix: str) -> None:
    """Raise for the first ``bad`` row; ``problem`` is formatted with ``v``, that row's value."""
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise FRFDataError(name, i, problem.format(v=arr[i].item()), fix)


def _check_finite(name: str, arr: np.ndarray) -> None:
    _reject(name, arr, ~np.isfinite(arr), "{v} is not a finite number",
            "remove the row or re-export the measurement without NaN/inf")


def _check_same_length(freq: np.ndarray, name: str, arr: np.ndarray) -> None:
    if arr.size != freq.size:
        raise FRFDataError(name, None, f"has {arr.size} values but freq_hz has {freq.size}",
                           "give one value per frequency")


def _check_frequencies(freq: np.ndarray) -> None:
    _check_finite("freq_hz", freq)
    _reject("freq_hz", freq, freq <= 0, "frequency {v:g} Hz is not positive",
            "drop DC and negative-frequency rows (the model is evaluated at s = j 2 pi f, f > 0)")
    step = np.diff(freq)
    bad = step <= 0
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0]) + 1
        if step[i - 1] == 0:
            raise FRFDataError("freq_hz", i, f"frequency {freq[i]:g} Hz repeats the previous row's",
                               "remove or average the duplicate rows")
        raise FRFDataError("freq_hz", i, f"frequency {freq[i]:g} Hz is below the previous row's {freq[i - 1]:g} Hz",
                           "sort the rows by increasing frequency")


def _columns(freq_hz: Any, **columns: Any) -> tuple[np.ndarray, list]:
    """Frequencies and finite value columns of the same length (errors name the column)."""
    freq = _as_1d("freq_hz", freq_hz)
    out = []
    for name, values in columns.items():
        arr = _as_1d(name, values)
        _check_same_length(freq, name, arr)
        _check_finite(name, arr)
        out.append(arr)
    return freq, out


def _lower(value: Any) -> Any:
    return value.strip().lower() if isinstance(value, str) else value


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, copy=True)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class FRFData:
    """A measured frequency response ``G_vq(j 2 pi f)`` (validated, read-only).

    Parameters
    ----------
    freq_hz : array_like
        Frequencies in Hz, 1-D, finite, > 0 and strictly increasing.
    response : array_like
        Complex response ``v2/q`` at each frequency (V/C), finite.

    Raises
    ------
    FRFDataError
        A ``ValueError`` naming the array, the first offending row index, the
        problem and the fix.

    See Also
    --------
    FRFData.from_re_im, FRFData.from_mag_phase : the usual constructors.
    """

    freq_hz: np.ndarray
    response: np.ndarray

    def __post_init__(self):
        freq = _as_1d("freq_hz", self.freq_hz)
        resp = _as_1d("response", self.response, dtype=complex)
        if freq.size == 0:
            raise FRFDataError("freq_hz", None, "is empty", "give at least one frequency")
        _check_same_length(freq, "response", resp)
        _check_frequencies(freq)
        _check_finite("response", resp)
        object.__setattr__(self, "freq_hz", _readonly(freq))
        object.__setattr__(self, "response", _readonly(resp))

    @classmethod
    def from_re_im(cls, freq_hz: Any, re: Any, im: Any) -> FRFData:
        """FRF from its real and imaginary parts.

        Parameters
        ----------
        freq_hz : array_like
            Frequencies in Hz (> 0, strictly increasing).
        re, im : array_like
            Real and imaginary parts of ``v2/q`` (V/C), one per frequency.
        """
        freq, (re_, im_) = _columns(freq_hz, re=re, im=im)
        return cls(freq, re_ + 1j * im_)

    @classmethod
    def from_mag_phase(cls, freq_hz: Any, magnitude: Any, phase: Any, *,
                       magnitude_unit: str = "linear", phase_unit: str = "deg") -> FRFData:
        """FRF from magnitude and phase.

        Parameters
        ----------
        magnitude : array_like
            ``|G|`` (``magnitude_unit="linear"``, must be >= 0) or
            ``20 log10 |G|`` (``magnitude_unit="db"``).
        phase : array_like
            ``arg G`` in degrees (``phase_unit="deg"``, the usual analyser
            export) or radians (``"rad"``).
        """
        # "dB" and "Deg" are the usual spellings
        magnitude_unit = check_choice("magnitude_unit", _lower(magnitude_unit), ("linear", "db"))
        phase_unit = check_choice("phase_unit", _lower(phase_unit), ("deg", "rad"))
        freq, (mag, ph) = _columns(freq_hz, magnitude=magnitude, phase=phase)
        if magnitude_unit == "linear":
            _reject("magnitude", mag, mag < 0, "linear magnitude {v:g} is negative",
                    "if the column is in dB, say so (magnitude_unit='db', CLI --mag-unit db)")
            lin = mag
        else:
            with np.errstate(over="ignore"):
                lin = 10.0 ** (mag / 20.0)
            _reject("magnitude", mag, ~np.isfinite(lin), "{v:g} dB overflows",
                    "check that the column is in dB and not linear")
        rad = ph if phase_unit == "rad" else np.deg2rad(ph)
        return cls(freq, lin * np.exp(1j * rad))

    @classmethod
    def from_control(cls, frd: Any) -> FRFData:
        """FRF from a SISO ``control.FrequencyResponseData`` (its ``omega`` in rad/s).

        Raises
        ------
        FRFDataError
            For a MIMO response or anything that is not an FRD object.
        """
        import control

        if not isinstance(frd, control.FrequencyResponseData):
            raise FRFDataError("response", None, f"must be a control.FrequencyResponseData, got "
                               f"{type(frd).__name__}", "build one with control.frd(response, omega)")
        if (frd.ninputs, frd.noutputs) != (1, 1):
            raise FRFDataError("response", None, f"has {frd.ninputs} inputs and {frd.noutputs} outputs",
                               "pass the single v2/q channel, e.g. frd[0, 0]")
        return cls(np.asarray(frd.omega, float) / (2 * np.pi), np.asarray(getattr(frd, "frdata", None) if hasattr(frd, "frdata") else frd.fresp,
                                                                          complex).reshape(-1))

    @property
    def n_points(self) -> int:
        """Number of measured frequencies."""
        return int(self.freq_hz.size)

    @property
    def w_rad_s(self) -> np.ndarray:
        """Angular frequencies ``2 pi f`` (rad/s)."""
        return 2 * np.pi * self.freq_hz

    @property
    def band_hz(self) -> tuple[float, float]:
        """Lowest and highest measured frequency (Hz)."""
        return float(self.freq_hz[0]), float(self.freq_hz[-1])

    @property
    def magnitude(self) -> np.ndarray:
        """``|G|`` at each frequency (V/C)."""
        return np.abs(self.response)

    @property
    def phase_deg(self) -> np.ndarray:
        """``arg G`` in degrees, wrapped to (-180, 180]."""
        return np.rad2deg(np.angle(self.response))

    def band(self, fmin_hz: float | None = None, fmax_hz: float | None = None) -> FRFData:
        """The points with ``fmin_hz <= f <= fmax_hz`` (e.g. to exclude higher modes)."""
        lo = -np.inf if fmin_hz is None else check_real("fmin_hz", fmin_hz, lo=0.0)
        hi = np.inf if fmax_hz is None else check_real("fmax_hz", fmax_hz, lo=0.0)
        if lo > hi:
            raise ValueError(f"fmin_hz = {lo:g} Hz is above fmax_hz = {hi:g} Hz; the band is empty (swap them?)")
        keep = (self.freq_hz >= lo) & (self.freq_hz <= hi)
        if not np.any(keep):
            raise ValueError(
                f"no measured frequency lies in [{lo:g}, {hi:g}] Hz; the data cover "
                f"{self.band_hz[0]:g}-{self.band_hz[1]:g} Hz"
            )
        return FRFData(self.freq_hz[keep], self.response[keep])
