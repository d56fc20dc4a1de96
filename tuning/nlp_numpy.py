"""The numpy path of the tuning NLP: the same constraint formulas evaluated for many points.

:class:`ProblemNumpy` is the half of :class:`tuning.nlp.Problem` that never
touches CasADi: the constraint groups in numpy (held to the NLP to 1e-12 by the
tests), the start-point screen, feasible epigraph values and full starting
vectors. :mod:`tuning.nlp` describes the whole problem.
"""

from __future__ import annotations

import numpy as np

from pmbc.model.poly import pshift, roots_rows, routh_column

from . import formulas as fm
from .nlp_plants import PlantSet
from .nlp_rows import BACKOFF, PHI_MAX, _complex_roots, _factors, _over, _stack_last, bounded_terms

__all__ = ["ProblemNumpy"]


class ProblemNumpy:
    """Numpy evaluation of a :class:`tuning.nlp.Problem` (a mixin: it reads the problem's layout).

    It uses the attributes :class:`tuning.nlp.Problem` sets when it is built
    (``spec``, ``nominal``, ``w0``, ``degree``, ``layout``, ``groups``,
    ``sigma_z``, ``w_hf``, the base grids ``z``, ``k``, ``theta``) and its
    ``_unpack`` of a parameter vector.
    """

    def _loop_numpy(self, U, D, Nv, Nd):
        U = np.atleast_2d(np.asarray(U, float))
        u = [U[:, i, None] for i in range(3)]
        NK, DK = fm.controller_polys(u, self.nominal, self.spec.c_t)
        cols = [[M[:, j] for j in range(M.shape[1])] for M in (D, Nv, Nd)]
        return (NK, DK), fm.loop_polys(NK, DK, *cols, self.spec.feedback_sign, self.w0)

    def _family_polys(self, L: fm.ZLoop, k, theta):
        """Coefficient arrays ``(n_x, n_tube, [n_par,] deg + 1)`` of char, the gain and the (complex) phase families."""
        A, B = L.A, L.B
        shape = np.broadcast_shapes(*[np.shape(c) for c in A + B])
        char = _stack_last(L.char, shape)
        (A3, B3), k3 = _over((A, B), np.asarray(k, float))
        gain = _stack_last(fm.gain_poly(A3, B3, k3), shape + (k3.size,))
        (A3, B3), t3 = _over((A, B), np.asarray(theta, float))
        pre, pim = fm.phase_poly(A3, B3, t3)
        phase = _stack_last(pre, shape + (t3.size,)) + 1j * _stack_last(pim, shape + (t3.size,))
        return char, gain, phase

    def groups_numpy(self, X: np.ndarray, D, Nv, Nd, lnP2, z, k, theta) -> dict[str, np.ndarray]:
        """Every constraint group for many points in numpy (same formulas, other scalar type).

        Parameters
        ----------
        X : ndarray (n_x, self.n_x)
            Full NLP vectors, for ``D.shape[0]`` tubes (the tube slots).
        D, Nv, Nd : ndarray (n_tube, deg + 1)
            The tubes' denominator, sensor-voltage and displacement numerators.
        lnP2 : ndarray (n_tube,)
            ``ln`` of each tube's squared open-loop peak.
        z, k, theta : ndarray
            Frequency grid (``w / w0``), gain factors and phase shifts, exchange points included.

        Returns
        -------
        dict
            ``{group: array}`` in the NLP's order when flattened per point.
        """
        X = np.atleast_2d(np.asarray(X, float))
        spec, n, nx, nt = self.spec, self.degree, X.shape[0], D.shape[0]
        t = X[:, 3, None]
        (NK, DK), L = self._loop_numpy(X[:, :3], D, Nv, Nd)
        A, B = L.A, L.B
        out: dict[str, np.ndarray] = {}
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            L3, z3 = _over(L, np.asarray(z, float))
            ft = fm.frequency_terms(L3.char, L3.A, L3.Td, L3.KS, z3)
            terms = bounded_terms(spec, ft, lambda: fm.hf_gain_term(NK, DK, self.w_hf),
                                  np.asarray(lnP2)[None, :, None], t[..., None], BACKOFF)
            out.update({name: terms[name] for name in terms if name in self.groups})
            if "hf_gain" in out:
                out["hf_gain"] = np.broadcast_to(out["hf_gain"], (nx, 1))
        char, gain, phase = self._family_polys(L, k, theta)
        char = np.broadcast_to(char, (nx, nt, n + 1))

        def ys(name, *shape):
            sl, _, _ = self.layout[name]
            Y = X[:, sl].reshape((nx,) + shape)
            return [Y[..., m] for m in range(Y.shape[-1])]

        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            yc = ys("y_char", nt, n)
            out["char"] = _stack_last(fm.factor_residual([char[..., m] for m in range(n + 1)], yc), (nx, nt))
            out["decay"] = _stack_last(fm.decay_terms(yc, self.sigma_z, n), (nx, nt))
            if "sector" in self.groups:
                out["sector"] = _stack_last(fm.sector_terms(yc, t, n), (nx, nt))
            if "gain" in self.groups:
                (A3, B3), k3 = _over((A, B), np.asarray(k, float))
                out["gain"] = _stack_last(fm.gain_routh(A3, B3, k3), (nx, nt, k3.size))
        if "phase" in self.groups:
            fam = np.broadcast_to(phase, (nx, nt) + phase.shape[-2:])
            yf = ys("y_phase", nt, fam.shape[-2], 2 * n)
            res = fm.complex_factor_residual([fam[..., m].real for m in range(n + 1)],
                                             [fam[..., m].imag for m in range(n + 1)], yf)
            out["phase"] = _stack_last(res, fam.shape[:-1])
        return {name: out[name] for name in self.groups}

    def g_numpy(self, X: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The constraint vector of :attr:`g_fn` for many points ``X (n, n_x)`` at once, in numpy.

        Same order as the CasADi vector; shape ``(n, n_g)``.
        """
        X = np.atleast_2d(np.asarray(X, float))
        (D, Nv, Nd, lnP2), z, k, theta = self._unpack(p)
        groups = self.groups_numpy(X, D, Nv, Nd, lnP2, z, k, theta)
        return np.concatenate([np.asarray(v).reshape(X.shape[0], -1) for v in groups.values()], axis=1)

    def screen(self, U: np.ndarray, plants: PlantSet, tubes) -> np.ndarray:
        """How far each point ``U (n, 3)`` is from meeting the constraints on the listed tubes.

        Routh-Hurwitz tests (:func:`model.poly.routh_column`) of the decay
        and gain families and the roots of the (complex) phase family count 1
        per failing polynomial; grid
        constraints (modulus, effort, roll-off) add their largest violation.
        0 means every constraint but the objective holds on the base grids.

        Parameters
        ----------
        U : ndarray (n, 3)
            Knob points ``(ln g, ln r_c/r, ln alpha)``.
        plants : PlantSet
        tubes : array of int
            Indices of the tubes of ``plants``.

        Returns
        -------
        ndarray (n,)
            The violation measure, 0 where the point is feasible.
        """
        U = np.atleast_2d(U)
        idx = np.asarray(tubes, int)
        (NK, DK), L = self._loop_numpy(U, plants.D[idx], plants.Nv[idx], plants.Nd[idx])
        worst = np.zeros(len(U))
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            L3, z3 = _over(L, self.z)
            ft = fm.frequency_terms(L3.char, L3.A, L3.Td, L3.KS, z3)
            # the untightened bounds (backoff 0): what verification will check
            terms = bounded_terms(self.spec, ft, lambda: fm.hf_gain_term(NK, DK, self.w_hf), None, None, 0.0)
            for name, v in terms.items():
                if name == "hf_gain":
                    worst += np.broadcast_to(np.maximum(v, 0.0), (len(U), 1))[:, 0]
                else:
                    worst += np.nan_to_num(np.maximum(v, 0.0), nan=np.inf).reshape(len(U), -1).max(axis=1)
        char, gain, phase = self._family_polys(L, self.k, self.theta)
        fams = [np.broadcast_to(_stack_last(pshift([char[..., m] for m in range(char.shape[-1])], self.sigma_z),
                                            char.shape[:-1]), (len(U), idx.size, char.shape[-1]))[:, :, None, :]]
        if self.use_gain:
            fams.append(np.broadcast_to(gain, (len(U), idx.size) + gain.shape[-2:]))
        for F in fams:
            col = routh_column([F[..., m] for m in range(F.shape[-1])])
            with np.errstate(divide="ignore", invalid="ignore"):
                ok = np.all(np.stack([np.asarray(c) > 0 for c in col[1:]]), axis=0)
            worst += np.sum(~ok, axis=(1, 2))
        if self.use_phase:
            # a complex polynomial: no Routh column; its roots decide
            r = _complex_roots(np.broadcast_to(phase, (len(U), idx.size) + phase.shape[-2:]))
            worst += np.sum(~np.all(r.real < 0, axis=-1), axis=(1, 2))
        return worst

    def initial_t(self, U: np.ndarray, plants: PlantSet, tubes, z_extra=()) -> np.ndarray:
        """A feasible epigraph value (or a safe phi) for each ``U (n, 3)`` over the listed tubes.

        Parameters
        ----------
        U : ndarray (n, 3)
            Knob points ``(ln g, ln r_c/r, ln alpha)``.
        plants : PlantSet
        tubes : array of int
            Indices of the tubes of ``plants`` to take the worst case over.
        z_extra : array, optional
            Exchange frequencies (``w / w0``) added to the base grid.

        Returns
        -------
        ndarray (n,)
            ``t`` slightly above the worst grid value (``damping_db``) or ``phi``
            slightly below the least damping ratio's angle (``damping_ratio``).
        """
        U = np.atleast_2d(U)
        idx = np.asarray(tubes, int)
        if self.spec.objective == "damping_db":
            _, L = self._loop_numpy(U, plants.D[idx], plants.Nv[idx], plants.Nd[idx])
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                L3, z3 = _over(L, np.r_[self.z, np.asarray(z_extra, float)])
                g = fm.frequency_terms(L3.char, L3.A, L3.Td, L3.KS, z3)[0] - 2.0 * np.log(plants.open_peak[idx])[None, :, None]
            g = np.where(np.isfinite(g), g, -np.inf).reshape(len(U), -1)
            return np.clip(np.max(g, axis=1) + 0.05, -79.0, 19.0)
        zeta = self.min_damping_ratio(U, plants, idx)
        return np.clip(np.arcsin(np.clip(np.nan_to_num(zeta, nan=0.0), 0.0, 0.999)) - 1e-3, 0.0, PHI_MAX)

    def _roots(self, C: np.ndarray) -> np.ndarray:
        return roots_rows(C.reshape(-1, C.shape[-1])).reshape(C.shape[:-1] + (C.shape[-1] - 1,))

    def min_damping_ratio(self, U: np.ndarray, plants: PlantSet, tubes) -> np.ndarray:
        """Least closed-loop damping ratio over the listed tubes per point (NaN if any is unstable).

        Parameters
        ----------
        U : ndarray (n, 3)
            Knob points ``(ln g, ln r_c/r, ln alpha)``.
        plants : PlantSet
        tubes : array of int
            Indices of the tubes of ``plants``.

        Returns
        -------
        ndarray (n,)
            ``min -Re(p) / |p|`` over the closed-loop poles of every listed tube.
        """
        U = np.atleast_2d(U)
        idx = np.asarray(tubes, int)
        _, L = self._loop_numpy(U, plants.D[idx], plants.Nv[idx], plants.Nd[idx])
        char, _, _ = self._family_polys(L, self.k, self.theta)
        r = self._roots(np.broadcast_to(char, (U.shape[0], idx.size, char.shape[-1])))
        with np.errstate(invalid="ignore", divide="ignore"):
            zeta = np.min(-r.real / np.abs(r), axis=(1, 2))
        return np.where(np.all(r.real < 0, axis=(1, 2)), zeta, np.nan)

    def start_x(self, U: np.ndarray, T, plants: PlantSet, tubes, p: np.ndarray) -> np.ndarray:
        """Full starting vectors ``(n_points, n_x)``: knobs, ``t`` and the factor variables.

        The factors come from the roots of each polynomial at the start (each
        complex pair a quadratic, real roots paired in order, for odd degree
        the last real root linear); empty tube slots copy the first tube.

        Parameters
        ----------
        U : ndarray (n_points, 3)
            Knob points ``(ln g, ln r_c/r, ln alpha)``.
        T : array (n_points,)
            Epigraph values or ``phi`` (:meth:`initial_t`).
        plants : PlantSet
        tubes : array of int
            Indices of the tubes in the tube slots.
        p : ndarray
            Parameter vector (:meth:`tuning.nlp.Problem.params`), for the exchange points.

        Returns
        -------
        ndarray (n_points, n_x)
        """
        U = np.atleast_2d(U)
        nu = U.shape[0]
        idx = np.asarray(tubes, int)
        idx = np.r_[idx, np.full(self.n_slots - idx.size, idx[0])]
        _, z, k, theta = self._unpack(p)
        _, L = self._loop_numpy(U, plants.D[idx], plants.Nv[idx], plants.Nd[idx])
        char, gain, phase = self._family_polys(L, k, theta)
        X = np.zeros((nu, self.n_x))
        X[:, :3] = U
        X[:, 3] = np.asarray(T, float).reshape(-1)
        blocks = [("y_char", np.broadcast_to(char, (nu, idx.size, char.shape[-1]))[:, :, None, :])]
        if self.use_phase:
            blocks.append(("y_phase", np.broadcast_to(phase, (nu, idx.size) + phase.shape[-2:])))
        for name, C in blocks:
            sl, rows, _ = self.layout[name]
            if name == "y_phase":
                R = _complex_roots(C).reshape(-1, rows // 2)
                Y = np.stack([R.real, R.imag], axis=-1).reshape(R.shape[0], rows)
                Y = np.where(np.isfinite(Y), Y, -1.0)
            else:
                R = self._roots(C)
                Y = np.array([_factors(r, rows) for r in R.reshape(-1, R.shape[-1])])
            X[:, sl] = Y.reshape(nu, -1)
        return X
