name: monod_chemostat
description: Monod chemostat (Henson & Seborg 1997 bioreactor), pole -Ks outside the box (tests)
states:
  - {name: X, unit: g/L}
  - {name: S, unit: g/L}
inputs:
  - {name: D, unit: 1/h}
perturbations:
  - {name: w, unit: "1", bound: 0.05}
outputs:
  - {name: yX, unit: g/L, expr: X}
parameters:
  mumax: 0.53
  Ks: 0.12
  Yxs: 0.4
  Sf: 4.0
definitions:
  mu: mumax*(1 + w)*S/(Ks + S)
dynamics:
  type: continuous
  integrator: rk4
  Ts: 0.25
  substeps: 1
  rhs:
    X: (mu - D)*X
    S: (Sf - S)*D - mu*X/Yxs
constraints:
  x: {min: [0.5, 0.2], max: [1.6, 2.5]}
  u: {min: [0.05], max: [0.5]}
mpc:
  horizon: 3
  Q: [1, 1]
  R: [1]
  T: [100]
design:
  lipschitz: {method: certified, grid: 3, random: 20000, seed: 0, margin: 0.01, local_starts: 1}
  setpoints:
    region: {min: [0.6], max: [1.5]}
scenario:
  x0: [1.0, 1.0]
  setpoints:
    - {y: [1.2], steps: 50}
  w: [0.02]
