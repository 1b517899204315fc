"""Where each decision variable and each constraint of P_Np(x, y_t) sits in the solver's vectors.

The NLP solver sees one decision vector ``z``, one constraint vector ``g`` and, through the
one wrapped call of a step, one input and one output vector. :class:`Blocks` names the
contiguous blocks of such a vector; :class:`OcpLayout` gives the four layouts of a
controller, so that no code unpacks the solver's output with running offsets.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Blocks:
    """Named contiguous blocks of a vector, in order.

    Attributes
    ----------
    slices : block name -> its slice of the vector (absent blocks are not listed).
    size : length of the whole vector.
    """

    slices: dict[str, slice]
    size: int

    @classmethod
    def of(cls, *parts: tuple[str, int]) -> Blocks:
        """The blocks ``(name, length)`` laid end to end; zero-length blocks are left out."""
        slices, start = {}, 0
        for name, length in parts:
            if length > 0:
                slices[name] = slice(start, start + length)
                start += length
        return cls(slices, start)

    def __getitem__(self, name: str) -> slice:
        return self.slices[name]

    def __contains__(self, name: object) -> bool:
        return name in self.slices

    def pack(self, **parts: Any) -> np.ndarray:
        """A vector of zeros with the given blocks filled (arrays flattened row-major)."""
        out = np.zeros(self.size)
        for name, value in parts.items():
            out[self.slices[name]] = np.asarray(value, dtype=float).reshape(-1)
        return out

    def split(self, vec: Any) -> dict[str, Any]:
        """Every block of a vector.

        Parameters
        ----------
        vec : (size,) numpy array or CasADi column
            The vector.

        Returns
        -------
        dict
            Block name -> its part of ``vec`` (numpy views, or CasADi sub-expressions).
        """
        return {name: vec[sl] for name, sl in self.slices.items()}


def shift_stages(a: np.ndarray, stages: int, last: np.ndarray | None = None) -> None:
    """In place: the ``stages`` blocks of ``a`` moved one stage earlier.

    Parameters
    ----------
    a : (stages·width,) a view of the stage-wise block of a vector.
    stages : number of stage blocks N.
    last : (width,) new value of the last block (default: kept as it was).
    """
    b = a.reshape(stages, -1)
    b[:-1] = b[1:]  # numpy buffers overlapping copies
    if last is not None:
        b[-1] = last


@dataclass(frozen=True)
class OcpLayout:
    """The layouts of the decision vector, the constraints and the wrapped solver call.

    Decision vector ``z`` (blocks of :attr:`z`): ``v`` = (v_0, …, v_{N−1}) (N·m, stage by
    stage), ``x_hat`` = (x̂_1, …, x̂_N) (N·n, multiple shooting only), ``y_s`` (p),
    ``y_s_copies`` = (y_s,1, …, y_s,N) (N·p, staged formulation only: y_s carried along the
    horizon as a state, so that every stage couples only with its neighbours), and
    ``x_s`` (n), ``u_s`` (m) when the plant has no closed form of g_x, g_u.

    Constraints ``g`` (blocks of :attr:`g`): ``defects`` x̂_{j+1} − f(x̂_j, u_j, 0) (N·n,
    multiple shooting), ``inputs`` u_j = K (x̂_j − x_s) + v_j (N·m), ``states`` x̂_1..x̂_N
    (N·n, single shooting), ``terminal`` V_f(x̂_N − x_s) (1), ``setpoints`` A y_s (k),
    ``copies`` y_s,j − y_s,j−1 (N·p, staged formulation; y_s,0 = y_s), and ``steady``
    (x_s − f(x_s, u_s, 0), y_s − h(x_s, u_s)) (n + p) without a closed form.

    The wrapped call of a step (:attr:`arg`, :attr:`out`) takes ``(z0, lam_x0, lam_g0, x,
    y_t)`` and returns ``(z, lam_x, lam_g, x_s, u_s, violation, cost, u0, x_pred)`` with
    ``x_pred`` the (N+1, n) prediction stored stage by stage.

    Attributes
    ----------
    n, m, p : int
        Numbers of states, inputs and outputs.
    N : int
        The horizon N_p.
    multiple : bool
        Multiple shooting (x̂_1..x̂_N are decision variables).
    closed_form : bool
        The plant gives g_x, g_u in closed form (x_s, u_s are not decision variables).
    staged : bool
        The staged formulation: multiple shooting with y_s copied to every stage (the
        blocks ``y_s_copies`` and ``copies``), solved by a structure-exploiting QP.
    z, g : Blocks
        The decision vector and the constraints of the NLP.
    arg, out : Blocks
        The input and the output of the wrapped solver call.
    """

    n: int
    m: int
    p: int
    N: int
    multiple: bool
    closed_form: bool
    staged: bool
    z: Blocks
    g: Blocks
    arg: Blocks
    out: Blocks

    @classmethod
    def build(
        cls,
        n: int,
        m: int,
        p: int,
        N: int,
        k: int,
        *,
        multiple: bool,
        closed_form: bool,
        staged: bool = False,
    ) -> OcpLayout:
        """The layout of P_Np for n states, m inputs, p outputs, horizon N, k rows of Y_t
        (``staged`` implies ``multiple``)."""
        free = 0 if closed_form else 1
        multiple = multiple or staged
        z = Blocks.of(
            ("v", N * m), ("x_hat", N * n * multiple), ("y_s", p), ("y_s_copies", N * p * staged),
            ("x_s", n * free), ("u_s", m * free),
        )  # fmt: skip
        g = Blocks.of(
            ("defects", N * n * multiple), ("inputs", N * m), ("states", N * n * (not multiple)),
            ("terminal", 1), ("setpoints", k), ("copies", N * p * staged),
            ("steady", (n + p) * free),
        )  # fmt: skip
        arg = Blocks.of(("z", z.size), ("lam_x", z.size), ("lam_g", g.size), ("x", n), ("y_t", p))
        out = Blocks.of(
            ("z", z.size), ("lam_x", z.size), ("lam_g", g.size), ("x_s", n), ("u_s", m),
            ("violation", 1), ("cost", 1), ("u0", m), ("x_pred", (N + 1) * n),
        )  # fmt: skip
        return cls(n, m, p, N, multiple, closed_form, staged, z, g, arg, out)

    def pack(
        self,
        v: np.ndarray,
        x_hat: np.ndarray,
        y_s: np.ndarray,
        x_s: np.ndarray,
        u_s: np.ndarray,
    ) -> np.ndarray:
        """The decision vector of a plan; blocks absent from the layout (``x_hat`` in single
        shooting, ``x_s, u_s`` with a closed form) are ignored; ``y_s_copies`` are y_s.

        Parameters
        ----------
        v, x_hat : (N, m), (N, n)
            The corrections v_0 .. v_{N−1} and the predicted states x̂_1 .. x̂_N.
        y_s, x_s, u_s : (p,), (n,), (m,)
            The artificial steady output, state and input.

        Returns
        -------
        (z.size,) array.
        """
        copies = np.tile(np.asarray(y_s, dtype=float).reshape(-1), self.N)
        given = {"v": v, "x_hat": x_hat, "y_s": y_s, "y_s_copies": copies, "x_s": x_s, "u_s": u_s}
        return self.z.pack(**{k: val for k, val in given.items() if k in self.z})

    def state_rows(self) -> slice:
        """The rows of ``g`` with one block of n per stage (defects or predicted states)."""
        return self.g["defects"] if self.multiple else self.g["states"]

    def shift_duals(self, lam_x: np.ndarray, lam_g: np.ndarray) -> None:
        """In place: the stage-wise multipliers moved one stage earlier (last stage kept).

        Parameters
        ----------
        lam_x : (z.size,)
            Multipliers of the bounds of z (those of x̂ and of the copies of y_s are shifted).
        lam_g : (g.size,)
            Multipliers of g (those of the defects or predicted states, of the inputs and of
            the copies of y_s).
        """
        if self.multiple:
            shift_stages(lam_x[self.z["x_hat"]], self.N)
        if self.staged:
            shift_stages(lam_x[self.z["y_s_copies"]], self.N)
            shift_stages(lam_g[self.g["copies"]], self.N)
        shift_stages(lam_g[self.state_rows()], self.N)
        shift_stages(lam_g[self.g["inputs"]], self.N)


__all__ = ["Blocks", "OcpLayout", "shift_stages"]
