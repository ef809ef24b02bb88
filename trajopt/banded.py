"""Cholesky factorisation of the solver's block-banded Gauss-Newton matrix, on one thread or split over two.

The matrix ``H`` couples ``T`` frames of ``n`` variables each; it is given by its upper blocks ``H_d`` (T - d, n, n),
``H[s, s + d] = H_d[s]`` for ``d < K`` (frame-major variables, half bandwidth ``u = K n - 1``).

On one thread it is LAPACK's banded Cholesky (``xPBTRF``, then two banded triangular solves ``xTBSV``). Split over
two (a nested dissection with one separator), the ``K - 1`` frames in the middle separate the frames before them
(``A``) from those after (``B``): ``H`` reads ``[[A, C_a, 0], [C_a^T, S, C_b^T], [0, C_b, B]]``, and

* ``A`` and ``B`` are factorised side by side by ``xPBTRF`` on two threads (called through ``ctypes``, which releases
  the GIL), ``B`` in reversed frame order, so that in both the frames next to the separator come last;
* then ``L_A^{-1} C_a`` is non-zero only in the last ``K - 1`` frames (forward substitution of a right-hand side that
  is zero before them), and so is ``L_B^{-1} C_b``: the separator's Schur complement
  ``S - (L_A^{-1} C_a)^T (L_A^{-1} C_a) - (L_B^{-1} C_b)^T (L_B^{-1} C_b)`` is a small dense matrix, from the trailing
  ``(K - 1) n`` square of each factor;
* a solve is a forward substitution on each side, the separator's dense solve, and a backward substitution on each
  side: the work of one banded solve (on this thread: the substitutions are memory-bound, and a hand-off to the
  worker costs about as much as it would save).

The factorisation is the same matrix's Cholesky in another variable order, so the solution is the same to rounding.
The two threads run the two halves side by side on two cores (timings: ``benchmarks/solver_design.md``).
"""
from __future__ import annotations

import ctypes
import functools

import numpy as np

from motionfix.threads import MIN_SPLIT_FRAMES
from motionfix.threads import both as _both

__all__ = ["BandedMatrix", "BandedFactor", "band_storage"]


def band_storage(blocks, frames: slice, dtype=np.float64, reverse: bool = False) -> np.ndarray:
    """LAPACK lower band storage ``(u + 1, F n)`` (column-major) of ``H`` over ``frames`` (F of them; in reversed
    frame order with ``reverse``, the variables within a frame in their order).

    In the storage ``ab[i - j, j] = H[i, j]`` (``i >= j``), so entry ``(a, b)`` of block ``H[s, s + d]``, which is
    ``H[(s + d) n + b, s n + a]``, lies at flat offset ``d n + s n (u + 1) + a u + b``: each band of blocks is one
    strided view, written without index arrays. Of a diagonal block only the entries with ``b >= a`` map into the
    band, and only they are written (the others alias entries of the storage that belong to other blocks). In
    reversed order the band-``d`` blocks are the transposed originals, last first. Lower storage because LAPACK's banded Cholesky is faster
    on it than on the upper one (``benchmarks/solver_design.md``). Float32 blocks into float32 storage are copied by compiled code where there is such code
    (:func:`trajopt.kernels.band_storage`: the same entries).
    """
    from numpy.lib.stride_tricks import as_strided

    from .kernels import band_storage as compiled

    if np.dtype(dtype) == np.float32:  # float32 blocks into float32 storage: the compiled copy, where there is one
        ab = compiled(blocks, frames.start, frames.stop, reverse)
        if ab is not None:
            return ab
    kmax = len(blocks)
    n = blocks[0].shape[1]
    lo, hi = frames.start, frames.stop
    f = hi - lo
    u = kmax * n - 1
    ab = np.zeros((u + 1, f * n), dtype, order="F")
    flat = ab.reshape(-1, order="F")
    es = flat.itemsize
    for d, hd in enumerate(blocks):
        if f - d <= 0:
            continue
        part = hd[lo:hi - d]
        if reverse:
            part = part[::-1] if d == 0 else part[::-1].transpose(0, 2, 1)
        view = as_strided(flat[d * n:], shape=(f - d, n, n), strides=(n * (u + 1) * es, u * es, es))
        if d == 0:
            np.copyto(view, part, where=_upper(n))
        else:
            view[...] = part
    return ab


@functools.lru_cache(maxsize=8)
def _upper(n: int) -> np.ndarray:
    """(n, n) mask of the upper triangle with the diagonal."""
    return np.triu(np.ones((n, n), bool))


def _dense(blocks, frames: slice) -> np.ndarray:
    """The dense symmetric ``H`` over ``frames`` in float64 (from its band storage: the same entries)."""
    ab = band_storage(blocks, frames, np.float64)
    size = ab.shape[1]
    source, lower, upper = _band_indices(ab.shape[0] - 1, size)
    values = ab.reshape(-1, order="F")[source]
    out = np.zeros(size * size)
    out[lower] = values
    out[upper] = values
    return out.reshape(size, size)


@functools.lru_cache(maxsize=8)
def _band_indices(u: int, size: int):
    """Flat indices of a band of half width ``u`` in a ``size`` square: into its column-major band storage, and
    into the row-major square below and above the diagonal."""
    i, j = np.tril_indices(size)
    keep = i - j <= u
    i, j = i[keep], j[keep]
    return (i - j) + j * (u + 1), i * size + j, j * size + i


# ---- LAPACK and BLAS through ctypes (scipy's own, by their Cython function pointers) ---------------------------------

@functools.lru_cache(maxsize=None)
def _routine(module: str, name: str):
    """A scipy LAPACK/BLAS routine as a ``ctypes`` function (the call releases the GIL)."""
    import importlib

    capsule = importlib.import_module(f"scipy.linalg.{module}").__pyx_capi__[name]
    get_name = ctypes.pythonapi.PyCapsule_GetName
    get_name.restype, get_name.argtypes = ctypes.c_char_p, [ctypes.py_object]
    get_pointer = ctypes.pythonapi.PyCapsule_GetPointer
    get_pointer.restype, get_pointer.argtypes = ctypes.c_void_p, [ctypes.py_object, ctypes.c_char_p]
    pointer = get_pointer(capsule, get_name(capsule))
    c_int_p = ctypes.POINTER(ctypes.c_int)
    if name.endswith("pbtrf"):  # (uplo, n, kd, ab, ldab, info)
        args = [ctypes.c_char_p, c_int_p, c_int_p, ctypes.c_void_p, c_int_p, c_int_p]
    else:  # tbsv: (uplo, trans, diag, n, k, a, lda, x, incx)
        args = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p, c_int_p, c_int_p, ctypes.c_void_p, c_int_p,
                ctypes.c_void_p, c_int_p]
    return ctypes.CFUNCTYPE(None, *args)(pointer)


def _prefix(dtype) -> str:
    return {np.dtype(np.float32): "s", np.dtype(np.float64): "d"}[np.dtype(dtype)]


def _pbtrf(ab: np.ndarray) -> int:
    """Factorise the lower band storage ``ab`` in place; LAPACK's ``info`` (> 0: not positive definite)."""
    n, kd, ld, info = (ctypes.c_int(v) for v in (ab.shape[1], ab.shape[0] - 1, ab.shape[0], 0))
    _routine("cython_lapack", _prefix(ab.dtype) + "pbtrf")(b"L", ctypes.byref(n), ctypes.byref(kd), ab.ctypes.data,
                                                          ctypes.byref(ld), ctypes.byref(info))
    return info.value


def _tbsv(factor: np.ndarray, x: np.ndarray, transpose: bool) -> None:
    """``x <- L^{-1} x`` (or ``L^{-T} x``) in place for the banded lower factor ``L`` in ``factor``."""
    n, k, ld, inc = (ctypes.c_int(v) for v in (factor.shape[1], factor.shape[0] - 1, factor.shape[0], 1))
    _routine("cython_blas", _prefix(factor.dtype) + "tbsv")(
        b"L", b"T" if transpose else b"N", b"N", ctypes.byref(n), ctypes.byref(k), factor.ctypes.data,
        ctypes.byref(ld), x.ctypes.data, ctypes.byref(inc))


def _not_positive_definite():
    from scipy.linalg import LinAlgError

    return LinAlgError("the Gauss-Newton matrix is not positive definite")


class BandedMatrix:
    """``H`` from its blocks ``H_d`` (T - d, n, n), in ``dtype``, ready to be factorised with any diagonal.

    ``threads=2`` splits it at a separator in the middle (see the module docstring) when each side keeps at least
    :data:`motionfix.threads.MIN_SPLIT_FRAMES` frames; otherwise it is factorised whole (LAPACK, on this thread).
    """

    def __init__(self, blocks, dtype=np.float64, threads: int = 1):
        self.kmax = len(blocks)
        self.t, self.n = blocks[0].shape[0], blocks[0].shape[1]
        self.dtype = np.dtype(dtype)
        self.diagonal = np.einsum("tii->ti", blocks[0]).reshape(-1).astype(np.float64)
        sep = self.kmax - 1
        self.split = threads > 1 and sep > 0 and self.t >= 2 * MIN_SPLIT_FRAMES + sep
        if not self.split:
            self.ab = band_storage(blocks, slice(0, self.t), self.dtype)
            return
        n = self.n
        f0 = (self.t - sep) // 2
        self.a = slice(0, f0)  # frames before the separator, in order
        self.s = slice(f0, f0 + sep)  # the separator
        self.b = slice(f0 + sep, self.t)  # frames after it, factorised last frame first
        self.ab_b, self.ab_a = _both(lambda: band_storage(blocks, self.b, self.dtype, reverse=True),
                                     lambda: band_storage(blocks, self.a, self.dtype))
        # the dense rows around the separator: the last `sep` frames of A, the separator, the first `sep` of B
        near = _dense(blocks, slice(f0 - sep, f0 + 2 * sep))
        m = sep * n
        self.sep_matrix = near[m:2 * m, m:2 * m]
        self.c_a = near[:m, m:2 * m]  # (m, m): A's last frames (in order) x the separator
        # B's first frames as they come last in B's reversed order: frames reversed, variables in order
        flip = (np.arange(sep)[::-1, None] * n + np.arange(n)[None]).reshape(-1)
        self.c_b = near[2 * m:, m:2 * m][flip]

    def factor(self, add: np.ndarray) -> "BandedFactor":
        """The Cholesky factor of ``H + diag(add)`` (``add``: (T n,) float64); raises ``LinAlgError`` where that is
        not positive definite."""
        diagonal = self.diagonal + add
        if not self.split:
            ab = self.ab.copy(order="F")
            ab[0] = diagonal
            if _pbtrf(ab) != 0:
                raise _not_positive_definite()
            return BandedFactor(self, ab)
        n = self.n
        d = diagonal.reshape(self.t, n)
        fa = self.ab_a.copy(order="F")
        fa[0] = d[self.a].reshape(-1)
        fb = self.ab_b.copy(order="F")
        fb[0] = d[self.b][::-1].reshape(-1)
        info_b, info_a = _both(lambda: _pbtrf(fb), lambda: _pbtrf(fa))
        if info_a != 0 or info_b != 0:
            raise _not_positive_definite()
        from scipy.linalg import solve_triangular

        m = self.c_a.shape[0]
        y_a = solve_triangular(_trailing_factor(fa, m), self.c_a, lower=True, check_finite=False)
        y_b = solve_triangular(_trailing_factor(fb, m), self.c_b, lower=True, check_finite=False)
        schur = self.sep_matrix + np.diag(d[self.s].reshape(-1) - np.diag(self.sep_matrix)) - y_a.T @ y_a \
            - y_b.T @ y_b
        try:
            chol = np.linalg.cholesky(schur)
        except np.linalg.LinAlgError:
            raise _not_positive_definite() from None
        return BandedFactor(self, (fa, fb, y_a, y_b, chol))


@functools.lru_cache(maxsize=8)
def _lower_indices(m: int):
    return np.tril_indices(m)


def _trailing_factor(factor: np.ndarray, m: int) -> np.ndarray:
    """The trailing (m, m) lower-triangular block of the banded lower factor, dense in float64."""
    i, j = _lower_indices(m)
    out = np.zeros((m, m))
    out[i, j] = factor[i - j, factor.shape[1] - m + j]
    return out


class BandedFactor:
    """A factor from :meth:`BandedMatrix.factor`; :meth:`solve` solves ``(H + diag(add)) x = b``."""

    def __init__(self, matrix: BandedMatrix, parts):
        self.matrix = matrix
        self.parts = parts

    def solve(self, b: np.ndarray) -> np.ndarray:
        """``x`` (T n,) float64 for ``b`` (T n,), computed in the factor's precision (the separator's in float64)."""
        mat = self.matrix
        if not mat.split:
            x = np.array(b, mat.dtype)
            _tbsv(self.parts, x, False)
            _tbsv(self.parts, x, True)
            return x.astype(np.float64)
        from scipy.linalg import cho_solve

        fa, fb, y_a, y_b, chol = self.parts
        n = mat.n
        m = y_a.shape[0]
        bb = np.asarray(b, float).reshape(mat.t, n)
        xa = bb[mat.a].reshape(-1).astype(mat.dtype)
        xb = bb[mat.b][::-1].reshape(-1).astype(mat.dtype)
        # the substitutions are memory-bound: on two threads they gain about what a thread hand-off costs
        _tbsv(fa, xa, False)  # L^{-1} b on each side
        _tbsv(fb, xb, False)
        # the separator: (S - Y^T Y) x_s = b_s - Y_a^T (L_A^{-1} b_a)_tail - Y_b^T (L_B^{-1} b_b)_tail
        rhs = bb[mat.s].reshape(-1) - y_a.T @ xa[-m:].astype(np.float64) - y_b.T @ xb[-m:].astype(np.float64)
        xs = cho_solve((chol, True), rhs, check_finite=False)
        # each side: L^{-T} (L^{-1} b - Y x_s), Y x_s non-zero in the tail only
        xa[-m:] -= (y_a @ xs).astype(mat.dtype)
        xb[-m:] -= (y_b @ xs).astype(mat.dtype)
        _tbsv(fa, xa, True)
        _tbsv(fb, xb, True)
        out = np.empty((mat.t, n))
        out[mat.a] = xa.reshape(-1, n)
        out[mat.s] = xs.reshape(-1, n)
        out[mat.b] = xb.reshape(-1, n)[::-1]
        return out.reshape(-1)
