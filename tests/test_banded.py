"""The solver's banded Cholesky (trajopt.banded): whole and split at a separator, against dense linear algebra."""
import numpy as np
import pytest
from scipy.linalg import LinAlgError

from trajopt.banded import MIN_SPLIT_FRAMES, BandedMatrix, band_storage


def _random_system(t: int, n: int, k: int, seed: int = 0):
    """A symmetric positive definite block-banded H = J^T J + 0.1 I (each residual block couples k frames) and its
    blocks H_d (t - d, n, n)."""
    rng = np.random.default_rng(seed)
    rows = []
    for s in range(t - k + 1):
        r = np.zeros((n, t * n))
        for a in range(k):
            r[:, (s + a) * n:(s + a + 1) * n] = rng.normal(size=(n, n)) * 0.3
        rows.append(r)
    jac = np.vstack(rows)
    h = jac.T @ jac + 0.1 * np.eye(t * n)
    blocks = [np.stack([h[s * n:(s + 1) * n, (s + d) * n:(s + d + 1) * n] for s in range(t - d)]) for d in range(k)]
    return h, blocks


def _from_storage(ab: np.ndarray) -> np.ndarray:
    size, u = ab.shape[1], ab.shape[0] - 1
    dense = np.zeros((size, size))
    for j in range(size):
        for i in range(j, min(size, j + u + 1)):
            dense[i, j] = dense[j, i] = ab[i - j, j]
    return dense


def test_band_storage_of_a_frame_range_in_either_order():
    t, n, k = 9, 3, 3
    h, blocks = _random_system(t, n, k)
    np.testing.assert_allclose(_from_storage(band_storage(blocks, slice(0, t))), h, atol=1e-12)
    lo, hi = 2, 8
    sub = h[lo * n:hi * n, lo * n:hi * n]
    np.testing.assert_allclose(_from_storage(band_storage(blocks, slice(lo, hi))), sub, atol=1e-12)
    # reversed frame order, each frame's variables in their order
    order = (np.arange(hi - lo)[::-1, None] * n + np.arange(n)[None]).reshape(-1)
    np.testing.assert_allclose(_from_storage(band_storage(blocks, slice(lo, hi), reverse=True)),
                               sub[np.ix_(order, order)], atol=1e-12)


@pytest.mark.parametrize("t,n,k", [(2 * MIN_SPLIT_FRAMES + 2, 4, 3), (2 * MIN_SPLIT_FRAMES + 21, 5, 3),
                                   (2 * MIN_SPLIT_FRAMES + 6, 3, 2), (2 * MIN_SPLIT_FRAMES + 3, 2, 4),
                                   (2 * MIN_SPLIT_FRAMES + 10, 4, 1)])
def test_split_factorisation_solves_like_dense(t, n, k):
    h, blocks = _random_system(t, n, k, seed=t)
    rng = np.random.default_rng(1)
    add = rng.random(t * n) * 0.05
    b = rng.normal(size=t * n)
    exact = np.linalg.solve(h + np.diag(add), b)
    whole = BandedMatrix(blocks, np.float64, threads=1)
    split = BandedMatrix(blocks, np.float64, threads=2)
    assert not whole.split
    assert split.split == (k > 1)
    np.testing.assert_allclose(whole.diagonal, np.diag(h), atol=1e-12)
    for matrix in (whole, split):
        factor = matrix.factor(add)
        np.testing.assert_allclose(factor.solve(b), exact, rtol=0, atol=1e-10 * np.abs(exact).max())
        # a factor answers any number of right-hand sides (the solver's chord steps reuse it)
        b2 = rng.normal(size=t * n)
        np.testing.assert_allclose(factor.solve(b2), np.linalg.solve(h + np.diag(add), b2), rtol=0,
                                   atol=1e-10 * np.abs(exact).max())
    # single precision: the float32 factor's error, whole or split alike
    for threads in (1, 2):
        x32 = BandedMatrix([bl.astype(np.float32) for bl in blocks], np.float32, threads).factor(add).solve(b)
        assert x32.dtype == np.float64
        assert np.abs(x32 - exact).max() < 1e-4 * np.abs(exact).max()


def test_short_systems_are_factorised_whole():
    h, blocks = _random_system(2 * MIN_SPLIT_FRAMES + 1, 3, 3)
    matrix = BandedMatrix(blocks, np.float64, threads=2)
    assert not matrix.split
    b = np.arange(h.shape[0], dtype=float)
    np.testing.assert_allclose(matrix.factor(np.zeros(h.shape[0])).solve(b), np.linalg.solve(h, b), atol=1e-9)


@pytest.mark.parametrize("threads", [1, 2])
def test_a_matrix_that_is_not_positive_definite_raises(threads):
    t, n, k = 2 * MIN_SPLIT_FRAMES + 4, 3, 3
    h, blocks = _random_system(t, n, k)
    negative = [-bl for bl in blocks]
    with pytest.raises(LinAlgError, match="not positive definite"):
        BandedMatrix(negative, np.float64, threads).factor(np.zeros(t * n))
    # positive definite on both sides of the separator, not at it: the Schur complement catches it
    matrix = BandedMatrix(blocks, np.float64, threads)
    add = np.zeros(t * n)
    middle = ((t - (k - 1)) // 2) * n
    add[middle] = -10.0 * np.abs(h).max() * t
    assert np.linalg.eigvalsh(h + np.diag(add)).min() < 0
    with pytest.raises(LinAlgError, match="not positive definite"):
        matrix.factor(add)
