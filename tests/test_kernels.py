"""trajopt.kernels: the compiled sparse Gauss-Newton products against the solver's dense numpy products, the row
grouping's invariants, the stage's Jacobian pattern against finite evidence, bad input, and the fallback."""
from __future__ import annotations

import numpy as np
import pytest

from trajopt import kernels, native
from trajopt import transcription as S
from trajopt.symbolic import evaluate_stages, pack_globals, stage_function


@pytest.fixture(scope="module")
def stage(skeleton):
    return stage_function(skeleton)


def test_jacobian_pattern_covers_every_nonzero(stage, walk):
    """No entry outside the structural pattern is ever non-zero (random corrections of a walk), and the pattern is
    sparse: a joint's position does not depend on the joints of other limbs."""
    x = np.random.default_rng(0).normal(0, 0.3, (walk.n_frames, stage.variables.size))
    _, jac = evaluate_stages(stage, x, walk.to_array(), pack_globals())
    pattern = stage.jacobian_pattern
    assert pattern.shape == jac.shape[1:] and not pattern.flags.writeable
    assert not np.any(jac[:, ~pattern])
    assert pattern.mean() < 0.3
    vl, fl = stage.variables, stage.features
    foot = fl.slices["position:left_ankle"]
    assert not pattern[foot, vl.slices["right_hip"]].any() and pattern[foot, vl.slices["left_hip"]].all()


def test_row_groups_partition_rows_and_cover_columns(stage):
    rows = np.arange(stage.variables.size, stage.features.size)
    g = kernels.row_groups(stage.jacobian_pattern, rows)
    np.testing.assert_array_equal(np.sort(g.rows), rows)  # every row in exactly one group
    for k in range(g.n_groups):
        cols = g.cols[g.col_ptr[k]:g.col_ptr[k + 1]]
        assert np.all(np.diff(cols) > 0)
        for r in g.rows[g.row_ptr[k]:g.row_ptr[k + 1]]:
            assert set(np.flatnonzero(stage.jacobian_pattern[r])) <= set(cols)
    assert g.n_groups < len(np.unique(stage.jacobian_pattern[rows], axis=0))  # the slack merged some sets


def _layout(stage, t: int, kmax: int = 3, seed: int = 1, coupled_from: int | None = None):
    """A random Jacobian with the stage's pattern, weights with zeros, row sums, and the dense path's structure; the
    rows of multi-frame terms start at ``coupled_from`` (default: after the variables' own rows and the hinges)."""
    rng = np.random.default_rng(seed)
    n, m = stage.variables.size, stage.features.size
    jac = rng.normal(size=(t, m, n)) * stage.jacobian_pattern
    jac[:, :n] = np.eye(n)  # the variables' own rows
    q = rng.uniform(0.5, 2.0, (kmax, t, m)) * (rng.uniform(size=(kmax, t, m)) > 0.2)
    coupled = np.arange(n + 4 if coupled_from is None else coupled_from, m - 30)
    q[1:, :, np.setdiff1d(np.arange(m), coupled)] = 0.0  # the farther bands: only rows of multi-frame terms
    h = rng.normal(size=(t, m))

    class Structure:
        x = slice(0, n)
        other = slice(n, m)
    Structure.coupled = slice(int(coupled[0]), int(coupled[-1]) + 1)
    return jac, q, h, Structure, np.union1d(np.arange(n, m), coupled)


@pytest.mark.parametrize("t, coupled_from", [(3, None), (4, None), (37, None), (37, 0)])
def test_kernel_matches_dense_products(stage, t, coupled_from):
    """Blocks and gradient equal the dense numpy path's (single-precision products to rounding, the gradient in
    double), computed whole and over two ranges of frames (the solver's two threads), also where the variables' own
    rows are in a multi-frame term (their band-0 weights on the diagonal, their farther bands as products)."""
    kmax = 3
    jac, q, h, structure, rows = _layout(stage, t, kmax, coupled_from=coupled_from)
    bp = kernels.band_products(stage.jacobian_pattern, rows, stage.variables.size)
    if bp is None:
        pytest.skip("no C compiler: the solver uses the numpy products")
    n = stage.variables.size
    dense = [np.empty((t - d, n, n), np.float32) for d in range(kmax)]
    S._band_products(jac, q, structure, np.float32, 0, t, dense)
    grad_dense = S._gradient(h, jac)
    for splits in ([0, t], [0, t // 2, t]):
        blocks = [np.full((t - d, n, n), np.nan, np.float32) for d in range(kmax)]
        grad = np.full((t, n), np.nan)
        for lo, hi in zip(splits[:-1], splits[1:]):
            bp(jac, q, h, lo, hi, blocks, grad)
        for d in range(kmax):
            scale = max(float(np.abs(dense[d]).max(initial=0.0)), 1.0)
            np.testing.assert_allclose(blocks[d], dense[d], rtol=0, atol=2e-6 * scale)
        np.testing.assert_allclose(grad, grad_dense, rtol=1e-12, atol=1e-12)


def test_kernel_refuses_bad_arrays(stage):
    jac, q, h, _, rows = _layout(stage, 5)
    bp = kernels.band_products(stage.jacobian_pattern, rows, stage.variables.size)
    if bp is None:
        pytest.skip("no C compiler")
    n = stage.variables.size
    blocks = [np.zeros((5 - d, n, n), np.float32) for d in range(3)]
    grad = np.zeros((5, n))
    with pytest.raises(ValueError, match="C-contiguous float64"):
        bp(jac.astype(np.float32), q, h, 0, 5, blocks, grad)
    with pytest.raises(ValueError, match="C-contiguous float64"):
        bp(jac, q, h, 0, 5, [b.astype(np.float64) for b in blocks], grad)
    with pytest.raises(ValueError, match="outside"):
        bp(jac, q, h, 2, 7, blocks, grad)


def test_no_compile_falls_back_to_numpy(stage, monkeypatch):
    """With compiling switched off nothing is built and the solver's structure has no kernel (dense products)."""
    monkeypatch.setenv("MOTIONFIX_NO_COMPILE", "1")
    kernels._library.cache_clear()
    try:
        assert not native.enabled()
        assert native.build(b"int f(void) { return 0; }", "probe", ("-O0", "-fPIC", "-shared")) is None
        assert kernels.band_products(stage.jacobian_pattern, [40, 41], stage.variables.size) is None
        blocks = [np.ones((4 - d, 2, 2), np.float32) for d in range(2)]
        assert kernels.band_storage(blocks, 0, 4) is None
        assert not kernels.band_matvec(blocks, np.ones((4, 2)), 0, 4, np.empty((4, 2)))
    finally:
        kernels._library.cache_clear()


def test_compiled_matvec_and_band_storage_match_numpy():
    """The compiled ``H v`` and band storage give the numpy paths' results (matvec to double rounding, storage exactly,
    in order and reversed, over sub-ranges), and decline arrays they do not take."""
    from trajopt import banded

    rng = np.random.default_rng(3)
    t, n, kmax = 23, 7, 3
    blocks = [rng.normal(size=(t - d, n, n)).astype(np.float32) for d in range(kmax)]
    v = rng.normal(size=(t, n))
    y = np.full_like(v, np.nan)
    if not kernels.band_matvec(blocks, v, 0, 0, y):
        pytest.skip("no C compiler")
    for lo, hi in ((0, 9), (9, t)):
        assert kernels.band_matvec(blocks, v, lo, hi, y)
    dense = np.matmul(blocks[0].astype(float), v[:, :, None])[:, :, 0]
    for d in range(1, kmax):
        dense[:-d] += np.matmul(blocks[d].astype(float), v[d:, :, None])[:, :, 0]
        dense[d:] += np.matmul(blocks[d].astype(float).transpose(0, 2, 1), v[:-d, :, None])[:, :, 0]
    np.testing.assert_allclose(y, dense, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(S._band_matvec(blocks, v, threads=2), dense, rtol=1e-13, atol=1e-13)
    assert not kernels.band_matvec([b.astype(float) for b in blocks], v, 0, t, y)  # float64 blocks: numpy's job
    assert not kernels.band_matvec(blocks, v.astype(np.float32), 0, t, y)
    for reverse in (False, True):
        for lo, hi in ((0, t), (4, 17), (5, 5)):
            compiled = kernels.band_storage(blocks, lo, hi, reverse)
            assert compiled.dtype == np.float32 and compiled.flags.f_contiguous
            np.testing.assert_array_equal(compiled, banded.band_storage(blocks, slice(lo, hi), np.float64,
                                                                        reverse).astype(np.float32))
    assert kernels.band_storage([b.astype(float) for b in blocks], 0, t) is None
