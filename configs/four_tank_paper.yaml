# Four-tank plant of the Sevilla HD-MPC benchmark (Limon et al. 2018), as in section 4 of
# Polver, Limon, Previdi, Ferramosca, "Robust tracking MPC for perturbed nonlinear systems".
# The valve ratios are uncertain: gamma_a = 0.3 + w1, gamma_b = 0.4 + w2, |w| <= 0.005.
# The paper's K and P (section 4) fixed, to compare: `rnmpct verify` says what holds for them.
# The paper's printed L tables are NOT used: rnmpct computes its own for this K.
name: four_tank_paper
description: Quadruple-tank process with uncertain three-way valve ratios

states:
  - {name: h1, unit: m, description: level of tank 1}
  - {name: h2, unit: m, description: level of tank 2}
  - {name: h3, unit: m, description: level of tank 3}
  - {name: h4, unit: m, description: level of tank 4}
inputs:
  - {name: qa, unit: m^3/h, description: flow of pump A}
  - {name: qb, unit: m^3/h, description: flow of pump B}
perturbations:
  - {name: w1, unit: "1", bound: 0.005, description: deviation of valve ratio gamma_a}
  - {name: w2, unit: "1", bound: 0.005, description: deviation of valve ratio gamma_b}
outputs:
  - {name: y1, unit: m, expr: h1}
  - {name: y2, unit: m, expr: h2}

parameters:
  S: 0.06
  a1: 1.31e-4
  a2: 1.51e-4
  a3: 9.27e-5
  a4: 8.82e-5
  g: 9.81
  gamma_a: 0.3
  gamma_b: 0.4

dynamics:
  type: continuous
  integrator: rk4
  Ts: 15
  substeps: 1
  rhs:
    h1: -a1/S*sqrt(2*g*h1) + a3/S*sqrt(2*g*h3) + (gamma_a + w1)/(3600*S)*qa
    h2: -a2/S*sqrt(2*g*h2) + a4/S*sqrt(2*g*h4) + (gamma_b + w2)/(3600*S)*qb
    h3: -a3/S*sqrt(2*g*h3) + (1 - gamma_b - w2)/(3600*S)*qb
    h4: -a4/S*sqrt(2*g*h4) + (1 - gamma_a - w1)/(3600*S)*qa

constraints:
  x: {min: [0.2, 0.2, 0.2, 0.2], max: [1.36, 1.36, 1.30, 1.30]}
  u: {min: [0.0, 0.0], max: [3.26, 4.0]}

mpc:
  horizon: 4
  Q: [5, 2.5, 1, 1]
  R: [0.01, 0.01]
  T: [1.0e4, 1.0e4]

# Closed form of the nominal equilibrium for a steady output (h1, h2) = (y1, y2):
# gamma_a qa + (1-gamma_b) qb = 3600 a1 sqrt(2 g y1), (1-gamma_a) qa + gamma_b qb = 3600 a2 sqrt(2 g y2).
steady_state:
  definitions:
    det: gamma_a*gamma_b - (1 - gamma_a)*(1 - gamma_b)
    s1: 3600*a1*sqrt(2*g*y1)
    s2: 3600*a2*sqrt(2*g*y2)
    qa_s: (gamma_b*s1 - (1 - gamma_b)*s2)/det
    qb_s: (gamma_a*s2 - (1 - gamma_a)*s1)/det
  x:
    h1: y1
    h2: y2
    h3: ((1 - gamma_b)*qb_s/(3600*a3))**2/(2*g)
    h4: ((1 - gamma_a)*qa_s/(3600*a4))**2/(2*g)
  u:
    qa: qa_s
    qb: qb_s

design:
  max_tries: 2
  # certified: branch and bound on interval enclosures (upper bounds); margin = its rtol
  lipschitz: {method: certified, grid: 4, random: 1000000, seed: 0, margin: 0.01, local_starts: 3}
  terminal:
    zeta: [0.95]        # the paper does not state its contraction factor
    rho: 0.1273         # the paper's terminal level
    lmi_grid: 9
    check_grid: 31
    K: [[-0.2117, -1.0663, 1.0632, -2.2400],
        [-2.9453, 0.3358, -2.9568, 1.5166]]
    # the printed P is symmetric to 4 digits except P[1,0] = -4.6425 vs P[0,1] = -4.6424
    P: [[23.7301, -4.6424, 10.2060, -8.5938],
        [-4.6424, 8.8324, -4.7139, 3.8709],
        [10.2060, -4.7139, 12.6887, -7.8934],
        [-8.5938, 3.8709, -7.8934, 9.4075]]
  setpoints:
    region: {min: [0.25, 0.25], max: [1.30, 1.30]}
    epsilon: 0.001
    grid: 61
    keep_area: 0.5

scenario:
  x0: [0.2837, 0.2943, 0.2168, 0.2864]
  setpoints:
    - {y: [0.65, 0.65], steps: 100}
    - {y: [0.35, 0.35], steps: 100}
    - {y: [0.60, 0.75], steps: 100}
    - {y: [0.90, 0.75], steps: 100}
  w: [0.0, 0.0]
