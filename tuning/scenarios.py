"""Deterministic scenario sets for robust (multi-model) tuning.

A robust design must keep every tube of a scenario set stable and within the
spec. The set is a full grid over ranges of the drift that matters for a
piezo tube (the same meanings as :meth:`model.Tube.perturbed`):

- resonance factor lambda (a2 -> lambda^2 a2, a1 -> lambda a1, K -> lambda^2 K),
- gain factor gamma (the whole plant, both outputs),
- the true piston-mode pole alpha_true of eq. (3) (rad/s, log-spaced), which
  the identification data of section 4 never pin down; ``None`` keeps the
  plant of eq. (4).

The grid includes every vertex of the box. It is built here, without the
robustness package (tuning and robustness do not import each other), so that
the sweeps and the tuner agree only through :class:`model.Tube`.

Beware: with the eq. (4) tube (no piston term) the paper's design has a DC
loop gain of -0.872 (positive feedback), so gain factors above ~1.146
destabilise it; with a piston pole the plant has no DC gain at all.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from pmbc import model
from pmbc.model import ConfigError, check_keys, json_safe
from pmbc.model._checks import check_int

from .spec import check_range

__all__ = ["ScenarioBox", "ScenarioSet", "scenario_box", "DEFAULT_BOX"]


@dataclass(frozen=True)
class ScenarioBox:
    """Ranges of the drift a robust design must survive.

    Parameters
    ----------
    resonance_factor : (float, float)
        Range of lambda (default 0.95-1.05).
    gain_factor : (float, float)
        Range of gamma (default 0.8-1.2).
    piston_pole : (float, float) or None
        Range of the true piston pole in rad/s, log-spaced (default 1-100);
        None: every scenario uses the plant of eq. (4).
    points_per_axis : int
        Grid points per range, >= 2 (the two ends are the vertices); a range
        with equal ends contributes one point.
    """

    resonance_factor: tuple = (0.95, 1.05)
    gain_factor: tuple = (0.8, 1.2)
    piston_pole: tuple | None = (1.0, 100.0)
    points_per_axis: int = 3

    def __post_init__(self):
        for name in ("resonance_factor", "gain_factor", "piston_pole"):
            value = getattr(self, name)
            if value is not None or name != "piston_pole":
                object.__setattr__(self, name, check_range(name, value, strict=False))
        object.__setattr__(self, "points_per_axis", check_int("points_per_axis", self.points_per_axis, lo=2, hi=50))

    def axes(self) -> dict[str, np.ndarray | None]:
        """The grid values of each axis (geometric for the piston pole)."""
        n = self.points_per_axis

        def lin(r):
            return np.array([r[0]]) if r[0] == r[1] else np.linspace(r[0], r[1], n)

        pp = None
        if self.piston_pole is not None:
            r = self.piston_pole
            pp = np.array([r[0]]) if r[0] == r[1] else np.geomspace(r[0], r[1], n)
        return {"resonance_factor": lin(self.resonance_factor), "gain_factor": lin(self.gain_factor),
                "piston_pole": pp}

    def build(self, nominal: model.Tube) -> ScenarioSet:
        """The full grid of perturbed copies of ``nominal`` (a batched tube)."""
        if not isinstance(nominal, model.Tube) or nominal.batch_size is not None:
            raise ValueError("nominal must be a single model.Tube (not a batch)")
        ax = self.axes()
        pp_axis = ax["piston_pole"] if ax["piston_pole"] is not None else [None]
        rows = list(itertools.product(ax["resonance_factor"], ax["gain_factor"], pp_axis))
        lam = np.array([r[0] for r in rows], float)
        gam = np.array([r[1] for r in rows], float)
        pp = None if ax["piston_pole"] is None else np.array([r[2] for r in rows], float)
        tubes = nominal.perturbed(resonance_factor=lam, gain_factor=gam,
                                  piston_pole=pp if pp is not None else "keep")
        return ScenarioSet(nominal=nominal, tubes=tubes, resonance_factor=lam, gain_factor=gam,
                           piston_pole=pp if pp is not None else nominal.piston_pole, box=self)

    def to_dict(self) -> dict:
        """The box (its factor ranges and grid size) as a JSON-safe dict.

        Returns
        -------
        dict
            One entry per field (numpy values as plain numbers and lists, NaN/inf as strings).
        """
        return json_safe({f.name: getattr(self, f.name) for f in fields(self)})

    @classmethod
    def from_dict(cls, table: Mapping[str, Any], section: str = "scenarios") -> ScenarioBox:
        """From a ``[scenarios]`` TOML table; ``piston_pole = false`` means eq. (4) (no piston term)."""
        names = [f.name for f in fields(cls)]
        check_keys(section, table, names)
        values = dict(table)
        for key in ("resonance_factor", "gain_factor", "piston_pole"):
            if isinstance(values.get(key), list):
                values[key] = tuple(values[key])
        if values.get("piston_pole", True) is False:
            values["piston_pole"] = None
        try:
            return cls(**values)
        except (ValueError, TypeError) as exc:
            raise ConfigError(f"[{section}] {exc}", key=section) from None


#: The drift of the robustness sweeps: resonance +-5 %, gain +-20 %, piston pole 1-100 rad/s.
DEFAULT_BOX = ScenarioBox()


@dataclass(frozen=True)
class ScenarioSet:
    """A batched set of perturbed tubes and how it was made.

    ``resonance_factor``, ``gain_factor`` and ``piston_pole`` are ``(n,)``
    arrays (``piston_pole`` may be the nominal tube's value or None).
    """

    nominal: model.Tube
    tubes: model.Tube
    resonance_factor: np.ndarray
    gain_factor: np.ndarray
    piston_pole: Any
    box: ScenarioBox | None = None

    @property
    def size(self) -> int:
        """Number of scenario tubes."""
        return self.tubes.batch_size or 1

    def to_dict(self) -> dict:
        """The set as a JSON-safe dict: its size, the box it came from and each tube's factors.

        Returns
        -------
        dict
        """
        return json_safe({
            "n_tubes": self.size,
            "box": None if self.box is None else self.box.to_dict(),
            "resonance_factor": self.resonance_factor,
            "gain_factor": self.gain_factor,
            "piston_pole": self.piston_pole,
        })


def scenario_box(nominal: model.Tube, resonance_factor=(0.95, 1.05), gain_factor=(0.8, 1.2),
                 piston_pole=(1.0, 100.0), points_per_axis: int = 3) -> ScenarioSet:
    """A deterministic scenario grid around ``nominal``, vertices included.

    ``points_per_axis = 4`` with the three default ranges gives 64 tubes.
    See :class:`ScenarioBox` for the meaning of each range.

    Parameters
    ----------
    nominal : model.Tube
        The tube the box is centred on.
    resonance_factor, gain_factor : tuple of float
        ``(low, high)`` factors on the bending resonance and on the gains.
    piston_pole : tuple of float
        ``(low, high)`` piston pole factors.
    points_per_axis : int
        Grid points per range, both ends included.

    Returns
    -------
    ScenarioSet
        ``points_per_axis ** 3`` tubes.
    """
    return ScenarioBox(resonance_factor, gain_factor, piston_pole, points_per_axis).build(nominal)
