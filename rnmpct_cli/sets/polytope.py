"""Feasible setpoints Y_t: a convex polytope of admissible steady outputs.

Eq. (rnmpct_feasible_setpoints) and Assumption 9 (Y_t convex and bounded): ``y_s`` is
admissible when ``x_s = g_x(y_s)``, ``u_s = g_u(y_s)`` satisfy the stage-N_p tightened
constraints with the inactive-constraint margin ε (eq. (rnmpct_inactive_constraints)),

    x_min + R(N_p) + ε <= x_s <= x_max − R(N_p) − ε,
    u_min + |K| R(N_p) + ε <= u_s <= u_max − |K| R(N_p) − ε,

and, so that the terminal set fits (Assumption 7.2-7.3), the ellipsoids ``Ω(y_s)`` and
``X_f(y_s)`` of a target level lie in Z_π(N_p−1) and Z_π(N_p). ``Y_t = {y : A y ≤ b}`` is
a convex polytope inside the admissible points, grown by cutting planes from the most
central admissible point: each cut passes through the inadmissible sample inside the
current polytope that is nearest to the centre, normal to the ray from the centre. Every
vertex and a dense sample of the interior are then re-checked; failures become new cuts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import DesignError, DesignFailure

MAX_SAMPLING_ROUNDS = 200
"""Rounds of rejection sampling in :meth:`Polytope.interior_samples` before it gives up
(each draws ``4 count`` points of the bounding box; Y_t fills far more than 1/800 of it)."""


@dataclass(frozen=True, eq=False)
class Polytope:
    """The convex polytope ``{y : A y ≤ b}`` (Y_t, Assumption 9).

    Attributes
    ----------
    A : (k, p) array
        Unit normals of the faces.
    b : (k,) array
        Offsets.
    vertices : (V, p) array
        Its vertices.
    """

    A: np.ndarray
    b: np.ndarray
    vertices: np.ndarray

    def contains(self, y: np.ndarray, tol: float = 1e-12) -> np.ndarray:
        """Membership of points.

        Parameters
        ----------
        y : (N, p) array
            The points.
        tol : float
            Slack on ``A y ≤ b``.

        Returns
        -------
        (N,) bool array
        """
        return (np.atleast_2d(y) @ self.A.T <= self.b + tol).all(axis=1)

    def distinct_vertices(self, rtol: float = 1e-6) -> np.ndarray:
        """The vertices without near-duplicates (two cuts meeting at almost one point).

        Parameters
        ----------
        rtol : float
            Two vertices are one when every coordinate differs by at most ``rtol`` times
            the largest side of the bounding box of the vertices.

        Returns
        -------
        (V', p) array
            The first vertex of each group of duplicates, in the stored order.
        """
        V = self.vertices
        if V.shape[0] == 0:
            return V
        tol = rtol * float(np.max(V.max(axis=0) - V.min(axis=0)))
        keep: list[int] = []
        for i in range(V.shape[0]):
            if not any(np.all(np.abs(V[i] - V[j]) <= tol) for j in keep):
                keep.append(i)
        return V[keep]

    @property
    def volume(self) -> float:
        """Area (p = 2) / volume of the polytope (length for p = 1)."""
        from scipy.spatial import ConvexHull

        if self.vertices.shape[1] == 1:
            return float(self.vertices.max() - self.vertices.min())
        return float(ConvexHull(self.vertices).volume)

    def interior_samples(self, count: int, seed: int = 0) -> np.ndarray:
        """Vertices, pairwise midpoints inside and ``count`` uniform points inside.

        Parameters
        ----------
        count : int
            Uniform interior points (rejection sampling in the bounding box).
        seed : int
            Seed of the sampling.

        Returns
        -------
        (M, p) array
            Vertices first.
        """
        if not (np.isfinite(self.A).all() and np.isfinite(self.b).all()) or not (
            np.isfinite(self.vertices).all() and self.vertices.size
        ):
            raise DesignError(
                "Y_t (setpoints/A, b, vertices): not finite or without vertices",
                DesignFailure.SETPOINT_POLYTOPE,
            )
        rng = np.random.default_rng(seed)
        lo, hi = self.vertices.min(axis=0), self.vertices.max(axis=0)
        pts = []
        found = 0
        for _ in range(MAX_SAMPLING_ROUNDS):
            if found >= count:
                break
            cand = lo + rng.random((4 * count, lo.size)) * (hi - lo)
            pts.append(cand[self.contains(cand)])
            found += len(pts[-1])
        else:
            if found < count:
                raise DesignError(
                    f"Y_t (setpoints/A, b, vertices): {found} of {count} samples of the "
                    f"bounding box of the vertices fell inside in {MAX_SAMPLING_ROUNDS} rounds: "
                    "the polytope is empty, degenerate or does not match its vertices",
                    DesignFailure.SETPOINT_POLYTOPE,
                )
        inner = np.concatenate(pts)[:count] if pts else np.zeros((0, lo.size))
        V = self.vertices
        mids = 0.5 * (V[:, None, :] + V[None, :, :]).reshape(-1, V.shape[1])
        mids = mids[self.contains(mids, tol=1e-9)]
        return np.concatenate([V, mids, inner])


def region_grid(lo: np.ndarray, hi: np.ndarray, k: int) -> np.ndarray:
    """A full grid of the box ``[lo, hi]`` with ``k`` points per axis.

    Parameters
    ----------
    lo, hi : (p,) arrays
        The box.
    k : int
        Points per axis (ends included).

    Returns
    -------
    (k^p, p) array
        The grid points, the last axis varying fastest.
    """
    axes = [np.linspace(a, b, k) for a, b in zip(lo, hi, strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, lo.size)


def halfspace_vertices(A: np.ndarray, b: np.ndarray, interior: np.ndarray) -> np.ndarray:
    """Vertices of the bounded polytope ``{A y ≤ b}`` with a strictly interior point."""
    from scipy.spatial import ConvexHull, HalfspaceIntersection

    if A.shape[1] == 1:
        a = A[:, 0]
        upper = np.min(b[a > 0] / a[a > 0])
        lower = np.max(b[a < 0] / a[a < 0])
        return np.array([[lower], [upper]])
    hs = HalfspaceIntersection(np.hstack([A, -b[:, None]]), interior)
    V = hs.intersections
    hull = ConvexHull(V)
    V = V[hull.vertices]
    # nearly parallel faces can give two vertices a rounding error apart: keep one
    scale = max(1.0, float(np.abs(V).max()))
    keep = [0]
    for i in range(1, len(V)):
        if np.min(np.linalg.norm(V[keep] - V[i], axis=1)) > 1e-9 * scale:
            keep.append(i)
    return V[keep]


def chebyshev_center(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre and radius of the largest ball in ``{A y ≤ b}`` (an LP)."""
    from scipy.optimize import linprog

    norms = np.linalg.norm(A, axis=1)
    p = A.shape[1]
    res = linprog(
        np.r_[np.zeros(p), -1.0],
        A_ub=np.hstack([A, norms[:, None]]),
        b_ub=b,
        bounds=[(None, None)] * p + [(0, None)],
        method="highs",
    )
    if res.status != 0:
        raise DesignError(
            "Y_t: the polytope of feasible setpoints is empty", DesignFailure.SETPOINT_POLYTOPE
        )
    return res.x[:p], float(res.x[p])


def inner_polytope(
    points: np.ndarray,
    admissible: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    max_cuts: int = 400,
) -> Polytope:
    """A convex polytope inside the admissible samples, within the box [lo, hi].

    Cutting planes from the most central admissible point (see the module doc), in
    coordinates scaled to the unit box.

    Parameters
    ----------
    points : (N, p) array
        Samples (a grid) of the box.
    admissible : (N,) bool array
        Which samples are admissible.
    lo, hi : (p,) arrays
        The box.
    max_cuts : int
        Bound on the cutting planes.

    Returns
    -------
    Polytope
        In the original coordinates.

    Raises
    ------
    DesignError
        ``NO_ADMISSIBLE_SETPOINT`` or ``SETPOINT_POLYTOPE``.
    """
    from scipy.spatial import cKDTree

    if not admissible.any():
        raise DesignError(
            "design.setpoints.region: no admissible steady output (steady state inside the "
            "tightened constraints) in the candidate region; enlarge the region or reduce "
            "the horizon / perturbation bound",
            DesignFailure.NO_ADMISSIBLE_SETPOINT,
        )
    scale = hi - lo
    Z = (points - lo) / scale
    good, bad = Z[admissible], Z[~admissible]
    p = Z.shape[1]
    # most central admissible point: farthest from inadmissible samples and the box edge
    d_edge = np.minimum(good, 1 - good).min(axis=1)
    d_bad = cKDTree(bad).query(good)[0] if len(bad) else np.full(len(good), np.inf)
    centre = good[np.argmax(np.minimum(d_edge, d_bad))]
    A = np.vstack([np.eye(p), -np.eye(p)])
    b = np.r_[np.ones(p), np.zeros(p)]
    for _ in range(max_cuts):
        inside = (bad @ A.T <= b + 1e-12).all(axis=1) if len(bad) else np.zeros(0, bool)
        if not inside.any():
            break
        cand = bad[inside]
        q = cand[np.argmin(np.linalg.norm(cand - centre, axis=1))]
        normal = (q - centre) / np.linalg.norm(q - centre)
        A = np.vstack([A, normal])
        b = np.r_[b, normal @ q - 1e-9]
    else:
        raise DesignError(
            "Y_t: too many cutting planes; use a coarser design.setpoints.grid",
            DesignFailure.SETPOINT_POLYTOPE,
        )
    A, b = _drop_redundant(A, b)
    c, radius = chebyshev_center(A, b)
    if radius <= 1e-9:
        raise DesignError(
            "Y_t: the polytope of feasible setpoints is degenerate (no interior)",
            DesignFailure.SETPOINT_POLYTOPE,
        )
    V = halfspace_vertices(A, b, c)
    # back to original coordinates: y = lo + scale * z  =>  (A / scale) y <= b + A (lo/scale)
    A_y = A / scale
    b_y = b + A_y @ lo
    norm = np.linalg.norm(A_y, axis=1)
    return Polytope(A_y / norm[:, None], b_y / norm, lo + V * scale)


def _drop_redundant(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Remove inequalities implied by the others (one LP each)."""
    from scipy.optimize import linprog

    keep = np.ones(len(b), dtype=bool)
    for i in range(len(b)):
        others = keep.copy()
        others[i] = False
        res = linprog(
            -A[i],
            A_ub=A[others],
            b_ub=b[others] + 1e-12,
            bounds=[(None, None)] * A.shape[1],
            method="highs",
        )
        if res.status == 0 and -res.fun <= b[i] + 1e-12:
            keep[i] = False
    return A[keep], b[keep]


def shrink(poly: Polytope, factor: float) -> Polytope:
    """Scale a polytope about its Chebyshev centre.

    Parameters
    ----------
    poly : Polytope
        The polytope.
    factor : float
        Scale factor in (0, 1).

    Returns
    -------
    Polytope
    """
    c, _ = chebyshev_center(poly.A, poly.b)
    b = poly.A @ c + factor * (poly.b - poly.A @ c)
    return Polytope(poly.A.copy(), b, c + factor * (poly.vertices - c))
