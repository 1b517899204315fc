"""The antenna of the corpus as a test case: its spec at a perturbation scale, a first try on
which Ass. 7.5 fails, and the linearised Ass. 7.5 by hand (its nominal model is linear:
x_s = (y, 0), u_s = 0, the same A + B K at every steady state)."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
from conftest import CONFIGS

from rnmpct_cli.design.capacity import scaled_spec
from rnmpct_cli.design.pipeline import step_gain, step_lipschitz, step_setpoints, step_tubes
from rnmpct_cli.design.types import Design
from rnmpct_cli.model.plant import Plant, build_plant
from rnmpct_cli.model.spec import InvarianceRetry, PlantSpec, load_spec

#: the contraction factors fixed (the spec gives none, so the plant's would be tried): the
#: measured premises of the tests are those of these
ZETAS = (0.8, 0.85, 0.9, 0.75, 0.7)


def antenna_spec(retry: InvarianceRetry, scale: float) -> PlantSpec:
    """The antenna at ``scale`` of its source's w̄, with :data:`ZETAS` and ``retry``."""
    spec = scaled_spec(load_spec(CONFIGS / "corpus" / "kothare_antenna.yaml"), scale)
    terminal = replace(spec.design.terminal, zeta=ZETAS)
    return replace(spec, design=replace(spec.design, invariance_retry=retry, terminal=terminal))


def first_try(spec: PlantSpec) -> tuple[Design, Plant]:
    """The steps of a first try up to Y_t (gain, tables, tubes, setpoints) at the spec's N_p."""
    plant = build_plant(spec)
    d = step_gain(Design(spec, horizon=spec.horizon), plant)
    d = step_lipschitz(d, plant)
    return step_setpoints(step_tubes(d), plant), plant


def holding_by_hand(d: Design, N: int) -> tuple[int, float]:
    """Grid outputs that can hold the linearised invariance at horizon N, and c(N)."""
    spec, K, P = d.spec, d.gain.K, d.gain.P
    lt = d.lipschitz
    F = [lt.L_w @ spec.w_bar]
    for _ in range(N):
        F.append(lt.L_x @ F[-1])
    R = [np.zeros(spec.n)]
    for j in range(N):
        R.append(R[-1] + F[j])
    # c: the largest P-norm over the vertices of the box F(N-1)
    c = max(
        float(np.sqrt(e @ P @ e))
        for e in (np.array(s) * F[N - 1] for s in itertools.product((-1, 1), repeat=spec.n))
    )
    # linearised contraction: A + B K is the same matrix at every steady state
    A = np.array([[1.0, 0.1], [0.0, 1 - 0.1 * 5.05]])
    B = np.array([[0.0], [0.1 * 0.787]])
    AK = A + B @ K
    Lc = np.linalg.cholesky(P)
    rz = np.linalg.norm(Lc.T @ AK @ np.linalg.inv(Lc.T), 2)
    need = rz * c / (1 - rz)
    Pi = np.linalg.inv(P)
    sx = np.sqrt(np.diag(Pi))
    su = float(np.sqrt((K @ Pi @ K.T)[0, 0]))
    eps = spec.design.setpoints.epsilon
    KR = [float((np.abs(K) @ r)[0]) for r in R]
    count = 0
    for y in d.setpoints.grid[:, 0]:
        xs, us = np.array([y, 0.0]), 0.0
        # slack of x_s and u_s in Z_pi(j): state-wise and of the input
        gx = [np.minimum(xs - spec.x_min - R[j], spec.x_max - R[j] - xs) for j in range(N + 1)]
        gu = [min(us - spec.u_min[0] - KR[j], spec.u_max[0] - KR[j] - us) for j in range(N + 1)]
        room = [min((gx[j] / sx).min(), gu[j] / su) for j in range(N + 1)]
        m0 = min(gx[N].min(), gu[N]) - eps
        if m0 >= 0 and room[N] >= need and room[N - 1] >= need + c:
            count += 1
    return count, c
