"""The transcription of a :class:`~trajopt.dynamics.problem.CentroidalProblem` into a sparse convex box QP over named
variables (``com`` (T, 3) m, ``lambda`` (A, 4) bw), in body-weight units (see :mod:`trajopt.dynamics`)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motionfix.conventions import GRAVITY, G

from .config import DynamicsConfig
from .problem import CentroidalProblem, difference_operator

__all__ = ["transcribe"]


@dataclass(frozen=True, eq=False)
class _QP:
    """A transcribed QP: ``min 1/2 x'Hx + g'x`` s.t. ``lbx <= x <= ubx``; ``index[name]`` are the positions of the
    named variables in ``x`` (``com`` (T, 3), ``lambda`` (A, 4))."""

    h: object  # scipy.sparse csc (n, n)
    g: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    index: dict
    pairs: np.ndarray  # (A, 2) (frame, point) of every force variable block
    edges: np.ndarray  # (A, 4, 3) pyramid edge directions


def _skew(v: np.ndarray) -> np.ndarray:
    """(..., 3, 3) cross-product matrices: ``skew(a) @ b == a x b``."""
    v = np.asarray(v, float)
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2)


def transcribe(problem: CentroidalProblem, config: DynamicsConfig = DynamicsConfig()) -> _QP:
    """The sparse QP of ``problem`` (see the module docstring), in body-weight units.

    Variables (positions in ``index``): ``com`` (T, 3), m; ``lambda`` (A, 4), bw: the pyramid-edge weights of the
    A allowed (frame, point) pairs in ``pairs``.
    """
    import scipy.sparse as sp

    from motionfix.centroidal import TORQUE_LENGTH_SCALE, friction_pyramids

    T = problem.n_frames
    pairs = np.argwhere(problem.allowed)  # (A, 2) frame-major
    n_pairs = len(pairs)
    n_c, n_l = 3 * T, 4 * n_pairs
    edges = (friction_pyramids(problem.normals[pairs[:, 0], pairs[:, 1]], problem.mu) if n_pairs
             else np.zeros((0, 4, 3)))
    weight = problem.weight
    ell = TORQUE_LENGTH_SCALE
    lam_cols = n_c + np.arange(n_l).reshape(n_pairs, 4)  # (A, 4)
    blocks_a, blocks_b = [], []

    # force residual rows (3T): (D2 c)/G - sum_e E lambda = g/G, scaled by 1/residual_sigma
    d2 = difference_operator(T, problem.dt, 2)
    a_force_c = sp.kron(d2, sp.eye(3), format="csr") / G
    rows = (3 * pairs[:, 0])[:, None, None] + np.arange(3)[None, :, None]  # (A, 3, 1)
    rows = np.broadcast_to(rows, (n_pairs, 3, 4))
    cols = np.broadcast_to(lam_cols[:, None, :], (n_pairs, 3, 4))
    vals = -np.swapaxes(edges, 1, 2)  # (A, 3 comps, 4 edges)
    a_force_l = sp.csr_matrix((vals.ravel(), (rows.ravel(), cols.ravel() - n_c)), shape=(n_c, n_l))
    b_force = np.tile(GRAVITY / G, T)
    s = 1.0 / config.residual_sigma
    blocks_a.append(sp.hstack([a_force_c, a_force_l]) * s)
    blocks_b.append(b_force * s)

    # torque residual rows (3T): sum (p - c0) x E lambda + [F0] x c = tau/(m g l) + [F0] x c0
    f0 = problem.force_linearization / weight  # (T, 3) bw
    c0 = problem.com_linearization
    skew = _skew(f0) / ell  # (T, 3, 3) blocks on the diagonal
    blk_r, blk_c = np.broadcast_arrays(3 * np.arange(T)[:, None, None] + np.arange(3)[:, None],
                                       3 * np.arange(T)[:, None, None] + np.arange(3))
    a_torque_c = sp.csr_matrix((skew.ravel(), (blk_r.ravel(), blk_c.ravel())), shape=(n_c, n_c))
    lever = (problem.points[pairs[:, 0], pairs[:, 1]] - c0[pairs[:, 0]]) / ell  # (A, 3)
    tvals = np.cross(lever[:, None, :], edges)  # (A, 4, 3) torque of each edge
    a_torque_l = sp.csr_matrix((np.swapaxes(tvals, 1, 2).ravel(), (rows.ravel(), cols.ravel() - n_c)),
                               shape=(n_c, n_l))
    b_torque = (problem.torque_required / (weight * ell) + np.einsum("tij,tj->ti", _skew(f0), c0) / ell).ravel()
    s = 1.0 / config.torque_sigma
    blocks_a.append(sp.hstack([a_torque_c, a_torque_l]) * s)
    blocks_b.append(b_torque * s)

    # CoM tracking rows (3T), and the acceleration of the correction (3T)
    s = 1.0 / config.com_sigma
    blocks_a.append(sp.hstack([sp.eye(n_c) * s, sp.csr_matrix((n_c, n_l))]))
    blocks_b.append(problem.com_reference.ravel() * s)
    d2x = sp.kron(d2, sp.eye(3), format="csr")
    s = 1.0 / config.shift_accel_sigma
    blocks_a.append(sp.hstack([d2x * s, sp.csr_matrix((n_c, n_l))]))
    blocks_b.append(d2x @ problem.com_reference.ravel() * s)

    # force regularisation and smoothness
    if n_l:
        if config.force_regularization > 0:
            blocks_a.append(sp.hstack([sp.csr_matrix((n_l, n_c)), sp.eye(n_l) * np.sqrt(config.force_regularization)]))
            blocks_b.append(np.zeros(n_l))
        if config.force_smoothness > 0:
            index = {(int(t), int(k)): i for i, (t, k) in enumerate(pairs)}
            nxt = np.array([[i, index[(int(t) + 1, int(k))]] for i, (t, k) in enumerate(pairs)
                            if (int(t) + 1, int(k)) in index], dtype=int).reshape(-1, 2)
            if len(nxt):
                m = len(nxt) * 4
                r = np.arange(m)
                ca = lam_cols[nxt[:, 0]].ravel() - n_c
                cb = lam_cols[nxt[:, 1]].ravel() - n_c
                diff = sp.csr_matrix((np.concatenate([-np.ones(m), np.ones(m)]),
                                      (np.concatenate([r, r]), np.concatenate([ca, cb]))), shape=(m, n_l))
                blocks_a.append(sp.hstack([sp.csr_matrix((m, n_c)), diff * np.sqrt(config.force_smoothness)]))
                blocks_b.append(np.zeros(m))
    a = sp.vstack(blocks_a, format="csc")
    b = np.concatenate(blocks_b)
    h = (a.T @ a).tocsc()
    g = -(a.T @ b)
    if n_l and config.timing_price > 0:
        optional = problem.optional[pairs[:, 0], pairs[:, 1]]
        # every edge has unit normal component: sum of an optional pair's lambdas is its normal force in bw
        g[lam_cols[optional].ravel()] += config.timing_price
    lbx = np.concatenate([(problem.com_reference - config.max_com_shift).ravel(), np.zeros(n_l)])
    ubx = np.concatenate([(problem.com_reference + config.max_com_shift).ravel(), np.full(n_l, np.inf)])
    # frame-major variable order (each frame's CoM, then its forces): H is banded, factorisations stay sparse
    frame = np.concatenate([np.repeat(np.arange(T), 3), np.repeat(pairs[:, 0], 4)])
    perm = np.argsort(frame, kind="stable")
    where = np.empty_like(perm)
    where[perm] = np.arange(len(perm))
    h = h[perm][:, perm].tocsc()
    index = {"com": where[:n_c].reshape(T, 3), "lambda": where[n_c:].reshape(n_pairs, 4)}
    return _QP(h, g[perm], lbx[perm], ubx[perm], index, pairs, edges)
