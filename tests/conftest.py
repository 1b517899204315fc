"""Shared fixtures: the four-tank spec, its plant, and the committed reference artifact."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rnmpct_cli.artifact import load_design
from rnmpct_cli.plant import Plant, build_plant
from rnmpct_cli.spec import LipschitzOptions, PlantSpec, load_spec

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
ARTIFACT = ROOT / "artifacts" / "four_tank.h5"

# The paper's printed values (section 4).
PAPER_K = np.array([[-0.2117, -1.0663, 1.0632, -2.2400], [-2.9453, 0.3358, -2.9568, 1.5166]])
PAPER_LX = np.array(
    [
        [0.9388, 0.0250, 0.1375, 0.0500],
        [0.0850, 0.9388, 0.0795, 0.1600],
        [0.1225, 0.0145, 0.8375, 0.0750],
        [0.0125, 0.0600, 0.0600, 0.8500],
    ]
)
PAPER_LW = np.array([[0.2400, 0.0125], [0.0088, 0.2638], [0.00006, 0.2675], [0.2450, 0.0125]])
PAPER_F = np.array(
    [
        [0.0019, 0.0022, 0.0025, 0.0028, 0.0032],
        [0.0020, 0.0025, 0.0031, 0.0036, 0.0041],
        [0.0020, 0.0021, 0.0022, 0.0023, 0.0025],
        [0.0019, 0.0019, 0.0020, 0.0020, 0.0021],
    ]
).T
PAPER_R = np.array(
    [
        [0, 0.0019, 0.0041, 0.0066, 0.0094],
        [0, 0.0020, 0.0046, 0.0076, 0.0112],
        [0, 0.0020, 0.0041, 0.0063, 0.0086],
        [0, 0.0019, 0.0038, 0.0058, 0.0078],
    ]
).T


@pytest.fixture(scope="session")
def spec() -> PlantSpec:
    return load_spec(CONFIGS / "four_tank.yaml")


@pytest.fixture(scope="session")
def cheap_spec(spec: PlantSpec) -> PlantSpec:
    """The four-tank spec with fewer Lipschitz samples (fast tests of the pipeline)."""
    lip = LipschitzOptions(grid=3, random=20_000, seed=0, margin=0.01, local_starts=1)
    return replace(spec, design=replace(spec.design, lipschitz=lip))


@pytest.fixture(scope="session")
def plant(spec: PlantSpec) -> Plant:
    return build_plant(spec)


@pytest.fixture(scope="session")
def reference():
    """The committed reference design ``artifacts/four_tank.h5``."""
    return load_design(ARTIFACT)


@pytest.fixture(scope="session")
def pendulum():
    """The pendulum of ``configs/pendulum.yaml``: (spec, plant, design, design log)."""
    from rnmpct_cli.pipeline import design_all

    spec = load_spec(CONFIGS / "pendulum.yaml")
    design, log = design_all(spec)
    return spec, build_plant(spec), design, log


def four_tank_steady_state(y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hand-derived equilibrium of the four-tank ODE for steady levels (h1, h2) = y.

    From dh3 = dh4 = 0: a3 sqrt(2 g h3) = (1-gb) qb/3600, a4 sqrt(2 g h4) = (1-ga) qa/3600;
    from dh1 = dh2 = 0 the 2x2 linear system in (qa, qb). An equilibrium of the ODE is a
    fixed point of every RK4 step.
    """
    S, g, ga, gb = 0.06, 9.81, 0.3, 0.4
    a1, a2, a3, a4 = 1.31e-4, 1.51e-4, 9.27e-5, 8.82e-5
    y = np.atleast_2d(y)
    rhs = np.stack([a1 * np.sqrt(2 * g * y[:, 0]), a2 * np.sqrt(2 * g * y[:, 1])], axis=1)
    M = np.array([[ga, 1 - gb], [1 - ga, gb]]) / 3600
    q = np.linalg.solve(M, rhs.T).T
    h3 = ((1 - gb) * q[:, 1] / 3600 / a3) ** 2 / (2 * g)
    h4 = ((1 - ga) * q[:, 0] / 3600 / a4) ** 2 / (2 * g)
    x = np.stack([y[:, 0], y[:, 1], h3, h4], axis=1)
    _ = S
    return x, q
