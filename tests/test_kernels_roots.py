"""Verified Aberth roots (model.kernels_roots) against closed forms, numpy.roots and the LAPACK path.

References: polynomials built here from known roots (``numpy.poly`` of chosen
factors), ``numpy.roots``, and those roots refined by Newton's method in
extended precision (``numpy.clongdouble``) written in this file; the LAPACK
path of ``model.poly.roots_rows`` (``PMBC_KERNELS=0``) for the rows the kernel
must hand back.
"""

import numpy as np
import pytest

from pmbc.model import kernels, kernels_roots, poly

pytestmark = pytest.mark.skipif(kernels.numba is None, reason="numba not installed")


def _extended_roots(C: np.ndarray) -> np.ndarray:
    """``numpy.roots`` of every row, refined by four Newton steps in extended precision."""
    C = np.atleast_2d(C)
    z = np.array([np.roots(c) for c in C]).astype(np.clongdouble)
    Cl = C.astype(np.longdouble)
    k = C.shape[1] - 1
    dC = Cl[:, :-1] * np.arange(k, 0, -1)
    for _ in range(4):
        p = np.zeros_like(z)
        d = np.zeros_like(z)
        for j in range(k + 1):
            p = p * z + Cl[:, j, None]
        for j in range(k):
            d = d * z + dC[:, j, None]
        z = z - p / d
    return z.astype(complex)


def _nearest_error(z: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Per reference root, the relative distance to the nearest computed root, and the matching is one-to-one."""
    dist = np.abs(ref[:, :, None] - z[:, None, :])
    nearest = np.argmin(dist, axis=2)
    assert np.all(np.sort(nearest, axis=1) == np.arange(z.shape[1])), "two roots matched the same reference root"
    return np.min(dist, axis=2) / np.abs(ref)


def _known_roots(rng, n: int, k: int, n_real: int) -> np.ndarray:
    """``n`` rows of ``k`` well-separated roots: ``n_real`` real, the rest in conjugate pairs."""
    n_pairs = (k - n_real) // 2
    out = np.empty((n, k), complex)
    for r in range(n):
        while True:
            real = rng.choice([-1, 1], n_real) * np.exp(rng.uniform(-2, 2, n_real))
            mod = np.exp(rng.uniform(-2, 2, n_pairs))
            ang = rng.uniform(0.2, np.pi - 0.2, n_pairs)
            upper = mod * np.exp(1j * ang)
            roots = np.concatenate([real, upper, upper.conj()])
            gap = np.abs(roots[:, None] - roots[None, :]) + np.eye(k) * 1e9
            if np.min(gap / np.abs(roots)[:, None]) > 0.05:
                break
        out[r] = roots
    return out


@pytest.mark.parametrize("k", [1, 2, 3, 4, 6, 8, 12])
def test_random_rows_are_verified_and_as_accurate_as_claimed(k):
    rng = np.random.default_rng(k)
    C = rng.normal(size=(1000, k + 1))
    z, ok = kernels_roots.aberth_rows(C)
    # well-separated roots: the kernel itself solves (nearly) every row, not the fallback
    assert ok.mean() >= 0.99, ok.mean()
    ref = _extended_roots(C[ok])
    good = np.all(np.isfinite(ref), axis=1)
    err = _nearest_error(z[ok][good], ref[good])
    # the verified radius is at most RTOL |z|; the refined reference is far more accurate than that
    assert np.max(err) <= kernels_roots.RTOL, np.max(err)
    # and in practice the roots are as good as LAPACK's polished eigenvalues
    assert np.median(err) <= 1e-15


@pytest.mark.parametrize("n_real", [0, 1, 2, 3, 6])
def test_closed_form_roots_with_exact_real_and_conjugate_structure(n_real):
    rng = np.random.default_rng(10 + n_real)
    k = 6 if n_real != 1 and n_real != 3 else 7
    roots = _known_roots(rng, 300, k, n_real)
    C = np.array([np.poly(r).real for r in roots]) * rng.uniform(0.1, 10.0, (300, 1))
    z, ok = kernels_roots.aberth_rows(C)
    # a few rows bunch seven roots within a factor of two: conditioned past RTOL, left to LAPACK
    assert ok.mean() >= 0.98, ok.mean()
    z, roots = z[ok], roots[ok]
    err = _nearest_error(z, roots)
    assert np.max(err) <= 1e-12, np.max(err)
    # real roots exactly on the axis; complex ones as exact conjugate pairs, upper first
    assert np.all(np.sum(z.imag == 0, axis=1) == n_real)
    cplx = z.imag != 0
    for r in range(0, z.shape[0], 7):
        zc = z[r][cplx[r]]
        np.testing.assert_array_equal(zc[1::2], zc[0::2].conj())
        assert np.all(zc[0::2].imag > 0)


def test_dynamic_range_over_twelve_decades():
    roots = np.array([[-1e-6, -1e-3, -1.0, -1e3, -1e6], [1e-5, -2e-2 + 1e-2j, -2e-2 - 1e-2j, 3e2, 4e5]])
    C = np.array([np.poly(r).real for r in roots])
    z, ok = kernels_roots.aberth_rows(C)
    assert ok.all()
    assert np.max(_nearest_error(z, roots)) <= 1e-12


def _bad_rows() -> np.ndarray:
    rows = [
        np.poly([1, 1, 2, 3]),  # double root
        np.poly([1, 1, 1, -2]),  # triple root
        np.poly([1, 1 + 1e-9, 2, 3]),  # a cluster below the verified radius
        np.poly([-1 + 1j, -1 - 1j, -1 + 1j, -1 - 1j]),  # a double complex pair
        [0.0, 1.0, 2.0, 3.0, 4.0],  # leading coefficient 0
        [1.0, np.nan, 2.0, 3.0, 4.0],
        [1.0, 2.0, np.inf, 3.0, 4.0],
    ]
    return np.array([np.asarray(r, float) for r in rows])


def test_rows_it_cannot_verify_are_flagged():
    _, ok = kernels_roots.aberth_rows(_bad_rows())
    assert not ok.any(), ok
    # and so are rows the iteration cap stops short of convergence
    C = np.random.default_rng(5).normal(size=(50, 9))
    assert not kernels_roots.aberth_rows(C, iterations=1)[1].any()


def test_roots_rows_hands_unverified_rows_to_lapack_and_keeps_the_trim_semantics(monkeypatch):
    rng = np.random.default_rng(7)
    good = rng.normal(size=(200, 5))
    bad = _bad_rows()
    zero_root = np.poly([0.0, 1.0, -2.0, 3.0])[None]  # verified exactly, or handed back: either way right
    C = np.concatenate([good[:100], bad, zero_root, good[100:]])
    C[50, :2] = 0.0  # a degree drop by two
    C[60] = 0.0  # an all-zero row
    saved = kernels.ENABLED
    try:
        kernels.ENABLED = True
        got = poly.roots_rows(C)
        with monkeypatch.context() as m:
            # the compiled path as it was before the kernel: every row through LAPACK and the compiled polish
            m.setattr(kernels_roots, "aberth_rows", lambda B, polish: (np.zeros((B.shape[0], B.shape[1] - 1), complex), np.zeros(B.shape[0], bool)))
            lapack = poly.roots_rows(C)
        kernels.ENABLED = False
        ref = poly.roots_rows(C)
    finally:
        kernels.ENABLED = saved
    assert got.shape == ref.shape == (C.shape[0], 4)
    # the same positions are NaN (trimmed degree first, lost roots last; non-finite rows all NaN)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
    assert np.all(np.isnan(got[[60, 105, 106]]))
    assert np.all(np.isnan(got[50, 2:])) and np.all(np.isfinite(got[50, :2]))
    # unverified rows went through the very same LAPACK path and polish: identical numbers
    np.testing.assert_array_equal(got[100:104], lapack[100:104])
    fin = np.all(np.isfinite(ref), axis=1)
    fin[100:107] = False
    np.testing.assert_allclose(np.sort_complex(got[fin]), np.sort_complex(ref[fin]), rtol=1e-11, atol=1e-14)
    # the leading-zero row (104) solved as a cubic
    assert np.isnan(got[104, 3])
    np.testing.assert_allclose(np.sort_complex(got[104, :3]), np.sort_complex(np.roots([1.0, 2.0, 3.0, 4.0])),
                               rtol=1e-12)


def test_bad_shape_is_rejected():
    with pytest.raises(ValueError, match="shape"):
        kernels_roots.aberth_rows(np.ones((3, 1)))
