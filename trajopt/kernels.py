"""The Gauss-Newton matrix's products in compiled C, on the Jacobian's structural sparsity.

The solver's blocks are ``H_d[s] = F_s^T diag(q_d[s]) F_{s + d}`` (:mod:`trajopt.solver`). A feature row depends only
on the root and the joints above it (a foot's position: 13 of the humanoid's 34 variables), so about three quarters
of every ``F_s`` are structural zeros (:attr:`trajopt.symbolic.Stage.jacobian_pattern`), and dense products spend
most of their work on them. Here the rows are grouped by their non-zero columns (:class:`RowGroups`: rows whose
column sets differ by a few columns share one padded set), each frame's Jacobian is packed once into small dense
per-group blocks in single precision, and each block pair adds a rank-``rows`` update to a few dozen entries of
``H_d[s]``; the per-group loops are plain C that the compiler vectorises.

The same library has the refinement's ``H v`` (:func:`band_matvec`, in double precision from the float32 blocks) and
the copy of the blocks into LAPACK's band storage (:func:`band_storage`). It is built once per machine
(:func:`trajopt.native.build`); where it is not (no compiler, ``MOTIONFIX_NO_COMPILE=1``), :func:`band_products` is
``None``, the other two decline, and the solver does the same work with numpy. The kernels run on a range of frames
and release the GIL (``ctypes``), so the solver gives each core half of the frames. The products equal the dense
single-precision ones to rounding (the same products, summed in another order); the band storage is the same.
"""
from __future__ import annotations

import ctypes
import functools
from dataclasses import dataclass

import numpy as np

__all__ = ["RowGroups", "row_groups", "BandProducts", "band_products", "band_matvec", "band_storage"]

#: SIMD width the per-group column sets are padded to (floats): one SSE register, what the baseline x86-64 build has
#: (wider vector types without -march=... live on the stack and are slower: ``benchmarks/solver_design.md``)
_LANES = 4

_SOURCE = r"""
#include <stdlib.h>
#include <string.h>
#define LANES %(lanes)d  /* a multiple of 4: the block's rows go four at a time */
typedef float lanes_t __attribute__((vector_size(LANES * sizeof(float))));

/* Frames lo..hi-1 of H_d[s] = F_s^T diag(q_d[s]) F_{s+d} (d < kmax, s + d < t) into out[d] + s n n (row-major
   n x n, single precision), and of the gradient grad[s] = F_s^T h[s] (t, n doubles, in double precision). jac:
   (t, m, n) row-major doubles; q: (kmax, t, m) and h: (t, m) doubles. Rows 0..n_identity-1 of F are the identity on
   variables 0..n_identity-1: in band 0 their weights go to the diagonal. The other rows are listed by group: group g
   has rows rows[row_ptr[g] .. row_ptr[g+1]) and columns cols[col_ptr[g] .. col_ptr[g+1]); rows of no group have no
   weight and no gradient. */
int motionfix_band_products(long t, long m, long n, long kmax, long lo, long hi, const double* jac,
                            const double* q, const double* h, long n_identity, long n_groups, const long* row_ptr,
                            const long* rows, const long* col_ptr, const long* cols, float* const* out,
                            double* grad) {
  long top = hi + kmax - 1 < t ? hi + kmax - 1 : t;
  long g, s, d, k, i, j, width = 0, max_cols = 0, max_rows = 0;
  long* offset = (long*) malloc((n_groups + 1) * sizeof(long));
  long* padded = (long*) malloc((n_groups + 1) * sizeof(long));
  float* acc = (float*) malloc(n * n * sizeof(float));
  float* block = NULL;
  float* scaled = NULL;
  long* active = NULL;
  float* packed = NULL;
  if (!offset || !padded || !acc) { free(offset); free(padded); free(acc); return -1; }
  for (g = 0; g < n_groups; ++g) {
    long nc = col_ptr[g + 1] - col_ptr[g], nr = row_ptr[g + 1] - row_ptr[g];
    padded[g] = (nc + LANES - 1) / LANES * LANES;
    offset[g] = width;
    width += nr * padded[g];
    if (padded[g] > max_cols) max_cols = padded[g];
    if (nr > max_rows) max_rows = nr;
  }
  block = (float*) malloc((max_cols * max_cols + 1) * sizeof(float));
  scaled = (float*) malloc((max_rows * max_cols + 1) * sizeof(float));
  active = (long*) malloc((max_rows + 1) * sizeof(long));
  packed = (float*) malloc(((top - lo) * width + 1) * sizeof(float));
  if (!block || !scaled || !active || !packed) {
    free(offset); free(padded); free(acc); free(block); free(scaled); free(active); free(packed);
    return -1;
  }
  /* each frame's Jacobian packed once: per group, its rows' entries in its columns (padding zero); the gradient
     of the frames in lo..hi-1 on the way */
  for (s = lo; s < top; ++s) {
    const double* f = jac + s * m * n;
    const double* hs = h + s * m;
    double* gs = grad + s * n;
    float* p = packed + (s - lo) * width;
    int own = s < hi;
    if (own) {
      for (i = 0; i < n; ++i) gs[i] = 0.0;
      for (i = 0; i < n_identity; ++i) gs[i] += hs[i];
    }
    for (g = 0; g < n_groups; ++g) {
      const long* c = cols + col_ptr[g];
      long nc = col_ptr[g + 1] - col_ptr[g], np_ = padded[g];
      for (k = row_ptr[g]; k < row_ptr[g + 1]; ++k) {
        const double* fr = f + rows[k] * n;
        float* dst = p + offset[g] + (k - row_ptr[g]) * np_;
        double hr = own && rows[k] >= n_identity ? hs[rows[k]] : 0.0;
        for (i = 0; i < nc; ++i) dst[i] = (float) fr[c[i]];
        for (; i < np_; ++i) dst[i] = 0.0f;
        if (hr != 0.0)
          for (i = 0; i < nc; ++i) gs[c[i]] += hr * fr[c[i]];
      }
    }
  }
  for (s = lo; s < hi; ++s) {
    for (d = 0; d < kmax && s + d < t; ++d) {
      const double* qd = q + (d * t + s) * m;
      const float* ps = packed + (s - lo) * width;
      const float* pd = packed + (s + d - lo) * width;
      memset(acc, 0, n * n * sizeof(float));
      for (g = 0; g < n_groups; ++g) {
        const long* c = cols + col_ptr[g];
        long nc = col_ptr[g + 1] - col_ptr[g], np_ = padded[g], nr = 0, jb;
        const float* ga = ps + offset[g];
        const float* gb = pd + offset[g];
        /* the group's rows with weight in this band, their left factors scaled by it (np_ entries, padding 0) */
        for (k = row_ptr[g]; k < row_ptr[g + 1]; ++k) {
          long r = rows[k];
          float w = (float) qd[r];
          const float* a = ga + (k - row_ptr[g]) * np_;
          if (w == 0.0f || (d == 0 && r < n_identity)) continue;
          for (i = 0; i < np_; ++i) scaled[nr * np_ + i] = w * a[i];
          active[nr++] = (k - row_ptr[g]) * np_;
        }
        if (!nr) continue;
        /* block (np_, np_) = sum over the rows of scaled^T b: four rows of the block and one register of lanes of
           columns at a time (four independent sums; the right factor's lanes loaded once for all four) */
        for (i = 0; i < np_; i += 4) {
          for (jb = 0; jb < np_; jb += LANES) {
            lanes_t s0 = {0}, s1 = {0}, s2 = {0}, s3 = {0};
            for (k = 0; k < nr; ++k) {
              lanes_t bv;
              const float* a = scaled + k * np_ + i;
              memcpy(&bv, gb + active[k] + jb, sizeof bv);
              s0 += a[0] * bv;
              s1 += a[1] * bv;
              s2 += a[2] * bv;
              s3 += a[3] * bv;
            }
            memcpy(block + i * np_ + jb, &s0, sizeof s0);
            memcpy(block + (i + 1) * np_ + jb, &s1, sizeof s1);
            memcpy(block + (i + 2) * np_ + jb, &s2, sizeof s2);
            memcpy(block + (i + 3) * np_ + jb, &s3, sizeof s3);
          }
        }
        for (i = 0; i < nc; ++i) {
          float* dst = acc + c[i] * n;
          const float* src = block + i * np_;
          for (j = 0; j < nc; ++j) dst[c[j]] += src[j];
        }
      }
      if (d == 0)
        for (i = 0; i < n_identity; ++i) acc[i * n + i] += (float) qd[i];
      memcpy(out[d] + s * n * n, acc, n * n * sizeof(float));
    }
  }
  free(offset); free(padded); free(acc); free(block); free(scaled); free(active); free(packed);
  return 0;
}

/* Rows lo..hi-1 of y = H v for the symmetric block-banded H given by its single-precision upper blocks
   blocks[d] (t - d, n, n), H[s, s + d] = blocks[d][s]; v and y (t, n) doubles, computed in double precision. */
void motionfix_band_matvec(long t, long n, long kmax, long lo, long hi, const float* const* blocks,
                           const double* v, double* y) {
  long s, d, a, b;
  for (s = lo; s < hi; ++s) {
    double* ys = y + s * n;
    for (a = 0; a < n; ++a) ys[a] = 0.0;
    for (d = 0; d < kmax; ++d) {
      if (s + d < t) { /* H[s, s + d] v[s + d] */
        const float* h = blocks[d] + s * n * n;
        const double* vs = v + (s + d) * n;
        for (a = 0; a < n; ++a) {
          double sum = 0.0;
          for (b = 0; b < n; ++b) sum += (double) h[a * n + b] * vs[b];
          ys[a] += sum;
        }
      }
      if (d > 0 && s - d >= 0) { /* H[s - d, s]^T v[s - d] */
        const float* h = blocks[d] + (s - d) * n * n;
        const double* vs = v + (s - d) * n;
        for (b = 0; b < n; ++b) {
          double vb = vs[b];
          const float* row = h + b * n;
          for (a = 0; a < n; ++a) ys[a] += (double) row[a] * vb;
        }
      }
    }
  }
}

/* LAPACK lower band storage ab ((u + 1) x (f n), column-major, u = kmax n - 1, single precision) of H over frames
   lo..hi-1 (f of them), in reversed frame order where reverse != 0: ab[i - j + j (u + 1)] = H[i, j], i >= j. */
void motionfix_band_storage(long t, long n, long kmax, long lo, long hi, int reverse, const float* const* blocks,
                            float* ab) {
  long f = hi - lo, u = kmax * n - 1, p, d, a, b;
  memset(ab, 0, (u + 1) * f * n * sizeof(float));
  for (p = 0; p < f; ++p) {
    for (d = 0; d < kmax && p + d < f; ++d) {
      /* the block at positions (p, p + d): H_d[lo + p], or in reversed order H_d[hi - 1 - p - d] transposed (a
         diagonal block as it is: its upper entries, as trajopt.banded.band_storage writes them) */
      const float* src = reverse ? blocks[d] + (hi - 1 - p - d) * n * n : blocks[d] + (lo + p) * n * n;
      float* col = ab + p * n * (u + 1) + d * n;
      int flip = reverse && d > 0;
      for (a = 0; a < n; ++a)
        for (b = d ? 0 : a; b < n; ++b)
          col[a * u + b] = flip ? src[b * n + a] : src[a * n + b];
    }
  }
  (void) t;
}
""" % {"lanes": _LANES}

#: -O3 for the vectorised inner loops; no -march: the cached library may be loaded on another CPU of a shared home
_CFLAGS = ("-O3", "-fPIC", "-shared")


@dataclass(frozen=True)
class RowGroups:
    """Feature rows grouped by their structural non-zero columns (CSR-like, int64).

    Attributes:
        row_ptr: (G + 1,) group ``g``'s rows are ``rows[row_ptr[g]:row_ptr[g + 1]]``.
        rows: (R,) feature rows, each in exactly one group.
        col_ptr: (G + 1,) group ``g``'s columns are ``cols[col_ptr[g]:col_ptr[g + 1]]``, ascending: every non-zero
            column of every row of the group (and a few zero ones, where rows with other columns share the group).
        cols: (sum of the groups' column counts,) variable indices.
    """

    row_ptr: np.ndarray
    rows: np.ndarray
    col_ptr: np.ndarray
    cols: np.ndarray

    @property
    def n_groups(self) -> int:
        return len(self.row_ptr) - 1


def row_groups(pattern: np.ndarray, rows, slack: int = 3) -> RowGroups:
    """Group ``rows`` of the (m, n) bool ``pattern`` by their non-zero columns: rows with the same columns share a
    group, and a group takes in the rows of another column set (largest sets first) where the union adds at most
    ``slack`` columns to either (the x, y and z rows of one point differ in their root translation column only)."""
    pattern = np.asarray(pattern, bool)
    by_columns: dict[tuple, list[int]] = {}
    for r in np.unique(np.asarray(rows, int)):
        by_columns.setdefault(tuple(np.flatnonzero(pattern[r])), []).append(int(r))
    groups: list[tuple[set, list[int]]] = []
    for columns, members in sorted(by_columns.items(), key=lambda kv: (-len(kv[0]), kv[0])):
        cs = set(columns)
        for g_cols, g_rows in groups:
            union = g_cols | cs
            if len(union) <= len(cs) + slack and len(union) <= len(g_cols) + slack:
                g_cols |= cs
                g_rows.extend(members)
                break
        else:
            groups.append((cs, list(members)))
    row_ptr = np.cumsum([0] + [len(g[1]) for g in groups])
    col_ptr = np.cumsum([0] + [len(g[0]) for g in groups])
    rows_out = np.array([r for g in groups for r in g[1]], np.int64)
    cols_out = np.array([c for g in groups for c in sorted(g[0])], np.int64)
    return RowGroups(row_ptr.astype(np.int64), rows_out, col_ptr.astype(np.int64), cols_out)


@functools.lru_cache(maxsize=1)
def _library():
    """The compiled kernels as ``ctypes`` functions ``(band_products, band_matvec, band_storage)``, or ``None``."""
    from . import native

    path = native.build(_SOURCE.encode(), "kernels", _CFLAGS)
    if path is None:
        return None
    try:
        lib = ctypes.CDLL(path)
        products, matvec, storage = (lib.motionfix_band_products, lib.motionfix_band_matvec,
                                     lib.motionfix_band_storage)
    except (OSError, AttributeError):
        return None
    i, p = ctypes.c_long, ctypes.c_void_p
    products.argtypes = [i, i, i, i, i, i, p, p, p, i, i, p, p, p, p, p, p]
    products.restype = ctypes.c_int
    matvec.argtypes = [i, i, i, i, i, p, p, p]
    matvec.restype = None
    storage.argtypes = [i, i, i, i, i, ctypes.c_int, p, p]
    storage.restype = None
    return products, matvec, storage


def _kernel():
    lib = _library()
    return None if lib is None else lib[0]


def _single_blocks(blocks) -> bool:
    """Whether ``blocks`` are the solver's C-contiguous float32 ``H_d`` (T - d, n, n)."""
    t, n = blocks[0].shape[0], blocks[0].shape[1]
    return all(b.dtype == np.float32 and b.flags.c_contiguous and b.shape == (t - d, n, n)
               for d, b in enumerate(blocks))


def band_matvec(blocks, v: np.ndarray, lo: int, hi: int, y: np.ndarray) -> bool:
    """Rows ``lo:hi`` of ``y = H v`` (``v``, ``y``: (T, n) float64, C-contiguous) for float32 blocks ``H_d``, in
    double precision; ``False`` (nothing done) where the kernel is not compiled or the arrays do not fit it."""
    lib = _library()
    t, n = v.shape
    if (lib is None or not _single_blocks(blocks) or blocks[0].shape[:2] != (t, n) or v.dtype != np.float64
            or y.dtype != np.float64 or not v.flags.c_contiguous or not y.flags.c_contiguous or y.shape != v.shape
            or not 0 <= lo <= hi <= t):
        return False
    ptrs = (ctypes.c_void_p * len(blocks))(*[b.ctypes.data for b in blocks])
    lib[1](t, n, len(blocks), lo, hi, ptrs, v.ctypes.data, y.ctypes.data)
    return True


def band_storage(blocks, lo: int, hi: int, reverse: bool = False) -> np.ndarray | None:
    """:func:`trajopt.banded.band_storage` of float32 blocks in float32, compiled; ``None`` where the kernel is not
    compiled or the blocks are not the solver's float32 ones."""
    lib = _library()
    if lib is None or not _single_blocks(blocks) or not 0 <= lo <= hi <= blocks[0].shape[0]:
        return None
    kmax, n = len(blocks), blocks[0].shape[1]
    ab = np.empty((kmax * n, (hi - lo) * n), np.float32, order="F")
    ptrs = (ctypes.c_void_p * kmax)(*[b.ctypes.data for b in blocks])
    lib[2](blocks[0].shape[0], n, kmax, lo, hi, int(reverse), ptrs, ab.ctypes.data)
    return ab


class BandProducts:
    """The kernel bound to one problem's layout: ``(jac, q, h, lo, hi, blocks, grad)`` fills frames ``lo:hi`` of the
    single-precision blocks ``H_d`` (T - d, n, n) and of the float64 gradient ``grad`` (T, n), ``F_s^T h[s]``, from
    the Jacobian ``jac`` (T, m, n) float64, the weights ``q`` (K, T, m) and the row sums ``h`` (T, m), float64 (the
    solver's layout).

    Args:
        pattern: (m, n) structural non-zeros of the Jacobian.
        rows: the feature rows with weight in any band (the others are never read).
        n_identity: rows ``0 .. n_identity - 1`` are the identity on the variables (their band-0 weights are added to
            the diagonal; in the farther bands they are rows like any other).
    """

    def __init__(self, kernel, pattern: np.ndarray, rows, n_identity: int):
        self._fn = kernel
        pattern = np.asarray(pattern, bool)
        self.m, self.n = pattern.shape
        self.n_identity = int(n_identity)
        self.groups = row_groups(pattern, rows)
        g = self.groups
        self._args = [g.n_groups, g.row_ptr.ctypes.data, g.rows.ctypes.data, g.col_ptr.ctypes.data,
                      g.cols.ctypes.data]

    def __call__(self, jac: np.ndarray, q: np.ndarray, h: np.ndarray, lo: int, hi: int, blocks, grad: np.ndarray
                 ) -> None:
        t = jac.shape[0]
        doubles = ((jac, (t, self.m, self.n)), (q, (len(blocks), t, self.m)), (h, (t, self.m)), (grad, (t, self.n)))
        if (any(a.dtype != np.float64 or not a.flags.c_contiguous or a.shape != shape for a, shape in doubles)
                or not grad.flags.writeable
                or any(b.dtype != np.float32 or not b.flags.c_contiguous or b.shape != (t - d, self.n, self.n)
                       for d, b in enumerate(blocks))):
            raise ValueError("band products need C-contiguous float64 jac (T, m, n), q (K, T, m), h (T, m), grad "
                             "(T, n) and float32 blocks (T - d, n, n)")
        if not 0 <= lo <= hi <= t:
            raise ValueError(f"frames {lo}:{hi} outside 0:{t}")
        out = (ctypes.c_void_p * len(blocks))(*[b.ctypes.data for b in blocks])
        flag = self._fn(t, self.m, self.n, len(blocks), lo, hi, jac.ctypes.data, q.ctypes.data, h.ctypes.data,
                        self.n_identity, *self._args, out, grad.ctypes.data)
        if flag != 0:
            raise MemoryError("band products: out of memory")


def band_products(pattern: np.ndarray | None, rows, n_identity: int) -> BandProducts | None:
    """A :class:`BandProducts` for this layout, or ``None`` where the kernel is not compiled or there is no
    pattern."""
    if pattern is None:
        return None
    kernel = _kernel()
    return None if kernel is None else BandProducts(kernel, pattern, rows, n_identity)
