"""Batched frequency-domain analysis: peak gains, crossovers and stability margins.

:func:`margins` is the public entry for any proper rational loop (a
python-control transfer function or a :class:`~pmbc.model.poly.Rational`,
scalar or batched): every gain and phase crossover with its frequency
(MATLAB's ``allmargin`` list), the gain, phase, delay, modulus and disk
margins (any skew) and the closed-loop verdict, as an :class:`AllMargins`.
:func:`loop_margins` is the batch kernel behind ``ClosedLoop.metrics``.
Convention everywhere: ``L`` in negative-feedback form, instability at
``L = -1``; for the tube loop ``L = -sign K G_v``.

The submodules: :mod:`.peaks` (peak gains), :mod:`.crossovers` (gain and
phase crossovers), :mod:`.disk` (what a disk margin guarantees),
:mod:`.batch` (:class:`Margins`, :func:`loop_margins`) and :mod:`.allmargins`
(:class:`AllMargins`, :func:`margins`). Every public name importable from
``pmbc.model.margins`` before the split still is. Note that
``pmbc.model.margins`` as an attribute of :mod:`pmbc.model` is the function
:func:`margins`; ``importlib.import_module("pmbc.model.margins")`` gives this
package.
"""

# _STABILITY_TOL stays reachable here: a test holds it equal to the loop's rule
from .allmargins import _STABILITY_TOL, AllMargins, margins  # noqa: F401
from .batch import Margins, loop_margins
from .crossovers import gain_crossovers, infinite_gain_crossover, phase_crossovers
from .disk import disk_gain_phase
from .peaks import peak_gain, peak_gains

__all__ = ["peak_gain", "peak_gains", "gain_crossovers", "phase_crossovers", "infinite_gain_crossover",
           "Margins", "loop_margins", "AllMargins", "margins", "disk_gain_phase"]
