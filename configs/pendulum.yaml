# A damped pendulum driven by a torque, with an uncertain damping coefficient:
# b = b0 (1 + w), |w| <= 0.2 -- a multiplicative, not additive, perturbation.
name: pendulum
description: Torque-driven damped pendulum with uncertain damping

states:
  - {name: th, unit: rad, description: angle from the downward vertical}
  - {name: om, unit: rad/s, description: angular velocity}
inputs:
  - {name: tau, unit: N m, description: applied torque}
perturbations:
  - {name: w, unit: "1", bound: 0.2, description: relative deviation of the damping}
outputs:
  - {name: y, unit: rad, expr: th}

parameters:
  m: 1.0
  l: 0.5
  g: 9.81
  b0: 0.5

dynamics:
  type: continuous
  integrator: rk4
  Ts: 0.05
  substeps: 2
  rhs:
    th: om
    om: -g/l*sin(th) - b0*(1 + w)/(m*l**2)*om + tau/(m*l**2)

constraints:
  x: {min: [-1.5, -3.0], max: [1.5, 3.0]}
  u: {min: [-6.0], max: [6.0]}

mpc:
  horizon: 5
  Q: [1.0, 0.1]
  R: [0.1]
  T: [100.0]

# equilibrium for a steady angle y: omega = 0, tau = m g l sin(y)
steady_state:
  x: {th: y, om: "0"}
  u: {tau: m*g*l*sin(y)}

design:
  lipschitz: {method: certified, grid: 5, random: 200000, seed: 0, margin: 0.01, local_starts: 2}
  terminal: {zeta: [0.9, 0.95, 0.8], lmi_grid: 9, check_grid: 41, lmi_slack: 0.1}
  setpoints:
    region: {min: [-1.4], max: [1.4]}
    epsilon: 0.001
    grid: 281
    keep_area: 0.7

scenario:
  x0: [0.0, 0.0]
  setpoints:
    - {y: [0.5], steps: 60}
    - {y: [-0.8], steps: 60}
    - {y: [1.6], steps: 60}
    - {y: [0.0], steps: 60}
  w: [0.1]
