name: pole_inside
description: A rational rate whose pole x = 1 lies inside the state box (tests)
states:
  - {name: x, unit: "1"}
inputs:
  - {name: u, unit: "1"}
perturbations:
  - {name: w, unit: "1", bound: 0.01}
outputs:
  - {name: y, unit: "1", expr: x}
dynamics:
  type: continuous
  integrator: rk4
  Ts: 0.1
  substeps: 1
  rhs:
    x: -x + 0.1*u/(x - 1) + w
constraints:
  x: {min: [0.0], max: [2.0]}
  u: {min: [-1.0], max: [1.0]}
mpc:
  horizon: 3
  Q: [1]
  R: [1]
  T: [100]
design:
  lipschitz: {method: certified, grid: 3, random: 2000, seed: 0, margin: 0.01, local_starts: 1, max_boxes: 20000}
  setpoints:
    region: {min: [0.2], max: [0.5]}
scenario:
  x0: [0.3]
  setpoints:
    - {y: [0.4], steps: 20}
  w: [0.0]
