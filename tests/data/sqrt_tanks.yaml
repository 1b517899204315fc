name: sqrt_tanks
description: Two cascaded tanks with Torricelli outflow a sqrt(2 g h) (Johansson 2000 parameters), levels from 0.5 cm (tests)
states:
  - {name: h1, unit: cm}
  - {name: h2, unit: cm}
inputs:
  - {name: v, unit: V}
perturbations:
  - {name: w, unit: "1", bound: 0.06}
outputs:
  - {name: y, unit: cm, expr: h2}
parameters:
  A: 28.0
  a: 0.071
  g: 981.0
  k: 3.33
dynamics:
  type: continuous
  integrator: rk4
  Ts: 5.0
  substeps: 1
  rhs:
    h1: -a/A*sqrt(2*g*h1) + k*(1 + w)/A*v
    h2: -a/A*sqrt(2*g*h2) + a/A*sqrt(2*g*h1)
constraints:
  x: {min: [0.5, 0.5], max: [20.0, 20.0]}
  u: {min: [0.0], max: [6.0]}
mpc:
  horizon: 3
  Q: [1, 1]
  R: [0.1]
  T: [100]
design:
  lipschitz: {method: certified, grid: 3, random: 20000, seed: 0, margin: 0.01, local_starts: 1}
  setpoints:
    region: {min: [5.0], max: [15.0]}
scenario:
  x0: [10.0, 10.0]
  setpoints:
    - {y: [12.0], steps: 50}
  w: [0.02]
