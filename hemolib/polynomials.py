"""Fast evaluation of tensor-product orthonormal Legendre bases.

The basis of a polynomial chaos expansion of total degree <= d in P variables
is Psi_alpha(u) = prod_i psi_{alpha_i}(u_i) with psi_n(u) = sqrt(2n+1) P_n(u),
orthonormal for the uniform distribution on [-1, 1]. The multi-indices alpha
come from chaospy, in chaospy's graded reverse-lexicographic order, so the
columns match ``chaospy.generate_expansion(d, dist, normed=True)``.

Evaluating chaospy's polynomial objects is far too slow for the analyses
(seconds per thousand points). Here the products are built along a prefix
tree of the multi-indices: the partial product over the first j variables
is shared by every term with the same first j exponents, which needs about a
quarter of the multiplications of term-by-term products. Values are built in
numba for blocks of points, the points innermost so that the loops vectorise;
contractions with coefficients are BLAS products per block. Gradients, needed
at few points at a time, come from a numba loop over the same tree, and
:class:`PointEvaluator` contracts values and gradients at single points (the
optimisers' access pattern) from the same kernels.
"""

from __future__ import annotations

import functools

import chaospy
import numpy as np
from numba import njit
from threadpoolctl import ThreadpoolController


def multi_indices(dim: int, degree: int) -> np.ndarray:
    """(K, dim) exponents of the total-degree basis, in chaospy's order."""
    return np.asarray(chaospy.glexindex(start=0, stop=degree + 1, dimensions=dim, graded=True,
                                        reverse=True, cross_truncation=1.0), dtype=np.int64)


def legendre(u: np.ndarray, degree: int) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal Legendre values and derivatives up to ``degree``.

    Parameters
    ----------
    u : numpy.ndarray
        Points in [-1, 1], any shape S.

    Returns
    -------
    values, derivatives : numpy.ndarray
        Shape S + (degree + 1,): psi_n(u) and psi_n'(u), n = 0..degree.
    """
    u = np.asarray(u, dtype=float)
    p, dp = _legendre_flat(np.ascontiguousarray(u).reshape(-1), degree)
    return p.reshape(u.shape + (degree + 1,)), dp.reshape(u.shape + (degree + 1,))


@njit(cache=True, error_model="numpy")
def _legendre_flat(u, degree):
    """Orthonormal Legendre values and derivatives (n, degree+1) at points u (n,).

    (n+1) P_{n+1} = (2n+1) u P_n - n P_{n-1};  P'_{n+1} = P'_{n-1} + (2n+1) P_n;
    psi_n = sqrt(2n+1) P_n.
    """
    p = np.zeros((u.size, degree + 1))
    dp = np.zeros((u.size, degree + 1))
    for i in range(u.size):
        p[i, 0] = 1.0
        if degree >= 1:
            p[i, 1] = u[i]
            dp[i, 1] = 1.0
        for n in range(1, degree):
            p[i, n + 1] = ((2 * n + 1) * u[i] * p[i, n] - n * p[i, n - 1]) / (n + 1)
            dp[i, n + 1] = dp[i, n - 1] + (2 * n + 1) * p[i, n]
        for n in range(degree + 1):
            norm = np.sqrt(2.0 * n + 1.0)
            p[i, n] *= norm
            dp[i, n] *= norm
    return p, dp


@functools.cache
def _blas_controller() -> ThreadpoolController:
    """One controller for the process: scanning the loaded libraries costs milliseconds."""
    return ThreadpoolController()


class TensorBasis:
    """A total-degree orthonormal Legendre basis with fast evaluation.

    Parameters
    ----------
    dim : int
        Number of variables P.
    degree : int
        Total degree d.

    Attributes
    ----------
    indices : numpy.ndarray
        (K, P) multi-indices in chaospy's order.
    """

    def __init__(self, dim: int, degree: int) -> None:
        self.dim = dim
        self.degree = degree
        self.indices = multi_indices(dim, degree)
        self._tree = _prefix_tree(self.indices)
        # the terms are the last level of the tree: term t is row _position[t] there
        self._first_leaf = int(self._tree[3].min())
        self._position = self._tree[3] - self._first_leaf
        self._term = np.argsort(self._position)

    @property
    def size(self) -> int:
        """Number of basis functions K."""
        return int(self.indices.shape[0])

    CHUNK = 512
    """Points per chunk of :meth:`project` (bounds its memory)."""

    def evaluate(self, u: np.ndarray) -> np.ndarray:
        """(n, K) basis values at points ``u`` (n, P) in [-1, 1]^P."""
        values = self._values(u)
        out = np.empty((self.size, values.shape[2]))
        self._sorted(values, out)
        return out[self._position].T

    def project(self, u: np.ndarray, coef: np.ndarray) -> np.ndarray:
        """``evaluate(u) @ coef`` (n, m) for coefficients ``coef`` (K, m), chunk by chunk."""
        values = self._values(u)
        n = values.shape[2]
        coef_sorted = np.ascontiguousarray(np.asarray(coef, dtype=float)[self._term].T)
        out = np.empty((coef_sorted.shape[0], n))
        buffer = np.empty((self.size, min(self.CHUNK, n)))
        # multi-threaded BLAS is several times slower than one thread at these shapes
        with _blas_controller().limit(limits=1, user_api="blas"):
            for i in range(0, n, self.CHUNK):
                chunk = values[:, :, i: i + self.CHUNK]
                width = chunk.shape[2]
                self._sorted(np.ascontiguousarray(chunk), buffer[:, :width])
                np.matmul(coef_sorted, buffer[:, :width], out=out[:, i: i + width])
        return out.T

    def _sorted(self, values: np.ndarray, out: np.ndarray) -> None:
        parent, var, deg, _ = self._tree
        _sorted_values(values, parent, var, deg, self._first_leaf, out)

    def gradient(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Basis values (n, K) and their gradients (n, K, P) with respect to u."""
        u = np.atleast_2d(np.asarray(u, dtype=float))
        values, derivatives = legendre(u, self.degree)
        parent, var, deg, leaf = self._tree
        return _evaluate_gradient(values, derivatives, parent, var, deg, leaf)

    def point_evaluator(self, coef: np.ndarray) -> "PointEvaluator":
        """A fast evaluator of ``evaluate(u) @ coef`` and its gradient at one point at a time.

        Parameters
        ----------
        coef : numpy.ndarray
            (K, m) coefficients, rows in the order of :attr:`indices`.
        """
        return PointEvaluator(self, coef)

    def _values(self, u: np.ndarray) -> np.ndarray:
        """One-dimensional values (P, d+1, n) at points ``u`` (n, P)."""
        u = np.atleast_2d(np.asarray(u, dtype=float))
        if u.shape[1] != self.dim:
            raise ValueError(f"points must have {self.dim} coordinates, got shape {u.shape}")
        values, _ = legendre(u.T, self.degree)  # (P, n, d+1)
        return np.ascontiguousarray(values.transpose(0, 2, 1))


def _prefix_tree(indices: np.ndarray):
    """Flatten the prefix tree of the multi-indices.

    Node j (j >= 1) is the prefix (alpha_0..alpha_v) with v = ``var[j]`` and
    alpha_v = ``deg[j]``; its parent is the prefix one variable shorter (node 0
    is the empty prefix). Parents come before their children; ``leaf[k]`` is
    the node of term k.
    """
    rows = [tuple(r) for r in indices.tolist()]
    ids: dict[tuple, int] = {(): 0}
    parent, var, deg = [0], [-1], [0]
    for v in range(indices.shape[1]):
        for prefix in sorted({r[: v + 1] for r in rows}):
            ids[prefix] = len(parent)
            parent.append(ids[prefix[:-1]])
            var.append(v)
            deg.append(prefix[-1])
    leaf = np.array([ids[r] for r in rows], dtype=np.int64)
    return (np.array(parent, dtype=np.int64), np.array(var, dtype=np.int64),
            np.array(deg, dtype=np.int64), leaf)


BLOCK = 64
"""Points whose partial products are built together (they stay in the L2 cache)."""


@njit(cache=True, error_model="numpy")
def _sorted_values(values, parent, var, deg, first_leaf, result):
    """Basis values into ``result`` (K, n), in tree order (the last level of the prefix tree).

    ``values`` (P, d+1, n) holds the one-dimensional values. The partial
    products are built for blocks of points with the points innermost, so that
    the loops vectorise; the cost is dominated by the per-node overhead, which
    the block width amortises.
    """
    n = values.shape[2]
    k = parent.size - first_leaf
    node = np.empty((parent.size, BLOCK))
    for start in range(0, n, BLOCK):
        width = min(BLOCK, n - start)
        for i in range(width):
            node[0, i] = 1.0
        for j in range(1, parent.size):
            p, v, e = parent[j], var[j], deg[j]
            if p < 0 or v < 0 or e < 0:  # never: tells the compiler the rows exist, so it vectorises
                continue
            for i in range(width):
                node[j, i] = node[p, i] * values[v, e, start + i]
        if start < 0 or first_leaf < 0:  # never: see above
            continue
        for t in range(k):
            for i in range(width):
                result[t, start + i] = node[first_leaf + t, i]


class PointEvaluator:
    """``basis.evaluate(u) @ coef`` and its gradient at single points.

    Optimisers evaluate an expansion at one point at a time, where the batch
    routines' per-call overhead dominates. The coefficients are stored once in
    the order of the prefix tree, so that a call is one pass over the tree and
    one matrix product. :attr:`arrays` holds what the compiled functions
    :func:`expansion_values` and :func:`expansion_gradient` take, for callers
    that are compiled themselves.

    Parameters
    ----------
    basis : TensorBasis
        The basis.
    coef : numpy.ndarray
        (K, m) coefficients, rows in the order of ``basis.indices``.

    Attributes
    ----------
    arrays : tuple
        (degree, parent, var, deg, first_leaf, coef_tree): the prefix tree and
        the (m, K) coefficients in tree order.
    """

    def __init__(self, basis: TensorBasis, coef: np.ndarray) -> None:
        coef = np.asarray(coef, dtype=float)
        if coef.ndim != 2 or coef.shape[0] != basis.size:
            raise ValueError(f"coefficients must have shape ({basis.size}, m), got {coef.shape}")
        self.dim = basis.dim
        parent, var, deg, _ = basis._tree
        self.arrays = (basis.degree, parent, var, deg, basis._first_leaf,
                       np.ascontiguousarray(coef[basis._term].T))
        self._indices_tree = basis.indices[basis._term]  # the terms' exponents in tree order

    def values(self, u: np.ndarray) -> np.ndarray:
        """(m,) expansion values at one point ``u`` (P,)."""
        return expansion_values(np.asarray(u, dtype=float), *self.arrays)

    def gradient(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(m,) expansion values and (m, P) gradient with respect to u at one point ``u`` (P,)."""
        nodes = np.zeros((self.arrays[1].size, self.dim + 1))
        out = expansion_gradient(np.asarray(u, dtype=float), *self.arrays, nodes)
        return out[:, 0], out[:, 1:]

    def held_parts(self, u: np.ndarray, held: int) -> np.ndarray:
        """The expansions as polynomials in the coordinate ``held``, the others at points ``u``.

        With the other coordinates of each point as given, the expansions at
        u_held = v are sum_e psi_e(v) parts[:, e, :] (psi_e the orthonormal
        Legendre polynomials): each term's product without its factor in
        ``held``, summed by that factor's degree.

        Parameters
        ----------
        u : numpy.ndarray
            (n, P) points (their ``held`` coordinate is not used).
        held : int
            The coordinate.

        Returns
        -------
        numpy.ndarray
            (n, d + 1, m) parts.
        """
        degree, parent, var, deg, first_leaf, coef = self.arrays
        return _held_parts(np.atleast_2d(np.asarray(u, dtype=float)), int(held), degree, parent,
                           var, deg, first_leaf, np.ascontiguousarray(coef.T),
                           np.ascontiguousarray(self._indices_tree[:, held]))


@njit(cache=True, error_model="numpy")
def expansion_values(u, degree, parent, var, deg, first_leaf, coef):
    """(m,) values of expansions with tree-ordered coefficients ``coef`` (m, K) at one point
    ``u`` (P,) (see :class:`PointEvaluator`)."""
    p, _ = _legendre_flat(u, degree)
    nodes = _node_products(p, parent, var, deg)
    return coef @ nodes[first_leaf:]


@njit(cache=True, error_model="numpy")
def expansion_gradient(u, degree, parent, var, deg, first_leaf, coef, nodes):
    """(m, P+1) values (column 0) and gradients with respect to u of expansions at one point
    ``u`` (P,); ``nodes`` (n_nodes, P+1) is work space, zero where :func:`_node_gradient`
    does not write."""
    p, dp = _legendre_flat(u, degree)
    _node_gradient(p, dp, parent, var, deg, nodes)
    return coef @ nodes[first_leaf:]


@njit(cache=True, error_model="numpy")
def _held_parts(u, held, degree, parent, var, deg, first_leaf, coef, held_degree):
    """(n, d+1, m) parts of :meth:`PointEvaluator.held_parts` at points ``u`` (n, P), for
    tree-ordered coefficients ``coef`` (K, m); ``held_degree`` (K,) is each term's exponent
    of ``held``."""
    k, m = coef.shape
    out = np.zeros((u.shape[0], degree + 1, m))
    for i in range(u.shape[0]):
        p, _ = _legendre_flat(u[i], degree)
        p[held, :] = 1.0  # the held factor left out of every product
        nodes = _node_products(p, parent, var, deg)
        for t in range(k):
            e, g = held_degree[t], nodes[first_leaf + t]
            for j in range(m):
                out[i, e, j] += coef[t, j] * g
    return out


@njit(cache=True, error_model="numpy")
def _node_products(values, parent, var, deg):
    """Partial products of every tree node at one point, from its 1-D values (P, d+1)."""
    g = np.empty(parent.size)
    g[0] = 1.0
    for j in range(1, parent.size):
        p, v, e = parent[j], var[j], deg[j]
        if p < 0 or v < 0 or e < 0:  # never: lets the compiler drop index wraparound
            continue
        g[j] = g[p] * values[v, e]
    return g


@njit(cache=True, error_model="numpy")
def _node_gradient(values, derivatives, parent, var, deg, g):
    """Partial products of every tree node and their gradients at one point into ``g``.

    ``values`` and ``derivatives`` (P, d+1) are the 1-D values at the point.
    Row j of ``g`` (n_nodes, P+1) holds node j's product and its derivatives
    with respect to u_0..u_{P-1}. A prefix over the first v+1 variables
    depends on those only: its other entries are never written, so ``g`` must
    hold zeros there (allocate it with ``np.zeros`` and reuse it).
    """
    g[0, 0] = 1.0
    for j in range(1, parent.size):
        p, v, e = parent[j], var[j], deg[j]
        if p < 0 or v < 0 or e < 0:  # never: lets the compiler drop index wraparound
            continue
        factor = values[v, e]
        for w in range(v + 1):  # the product and its derivatives in u_0..u_{v-1}
            g[j, w] = g[p, w] * factor
        g[j, v + 1] = g[p, 0] * derivatives[v, e]


@njit(cache=True)
def _evaluate_gradient(values, derivatives, parent, var, deg, leaf):
    """Basis values (n, K) and gradients (n, K, P) from 1-D values (n, P, d+1)."""
    n, dim = values.shape[0], values.shape[1]
    out = np.empty((n, leaf.size))
    grad = np.empty((n, leaf.size, dim))
    nodes = np.zeros((parent.size, dim + 1))
    for i in range(n):
        _node_gradient(values[i], derivatives[i], parent, var, deg, nodes)
        for t in range(leaf.size):
            out[i, t] = nodes[leaf[t], 0]
            for w in range(dim):
                grad[i, t, w] = nodes[leaf[t], w + 1]
    return out, grad
