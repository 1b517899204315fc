# Exothermic CSTR, A -> B, first order (Seborg, Edgar, Mellichamp & Doyle, "Process Dynamics
# and Control", CSTR example; Henson & Seborg 1997): V = 100 L, Caf = 1 mol/L, Tf = 350 K,
# rho = 1000 g/L, Cp = 0.239 J/(g K), -dH = 5e4 J/mol, E/R = 8750 K, k0 = 7.2e10 1/min,
# UA = 5e4 J/(min K). The nominal point (c, T, Tc, q) = (0.5 mol/L, 350 K, 300 K, 100 L/min)
# is open-loop UNSTABLE (linearisation eigenvalues -0.45 and +2.83 1/min).
#
#   dc/dt = D (Caf - c) - k0 (1 + w) exp(-E/(R T)) c
#   dT/dt = D (Tf - T) + beta k0 (1 + w) exp(-E/(R T)) c + gamma (Tc - T)
#   beta = -dH/(rho Cp) = 209.205 K L/mol,  gamma = UA/(V rho Cp) = 2.09205 1/min
#
# Uncertainty: the pre-exponential factor is k0 (1 + w) with |w| <= 0.05 (+-5 %).
# Inputs: coolant temperature Tc and feed flow, as dilution rate D = q/V (one output per
# input): the outputs are the reactor temperature T [K] and the concentration c [mol/L].
# Scaling: th = (T - 350 K)/10 K and u = (Tc - 300 K)/10 K, so that every state and input is O(1).
# Time in minutes; Ts = 0.02 min (1.2 s), one RK4 step per sample.
#
# Why these choices (the offline design is conservative, see docs/method.md):
# * Two inputs. With Tc alone the concentration mode is only as fast as its zero dynamics
#   (about 1 + k = 2 1/min), and Ass. 7.5 (f(Omega) in X_f with Omega inflated by F(N_p - 1))
#   then admits only |w| <= ~1 %. The feed flow makes both modes fast (zeta ~ 0.14 per
#   sample) and +-5 % designs.
# * With this strong prestabilising gain K the tube contracts (spectral radius of L_x ~ 0.6,
#   F(j) shrinks), so a longer horizon costs little: N_p = 1..6 all design; the input
#   tightening |K| R(N_p) is what shrinks Y_t as N_p grows (area 1.36 at N_p = 1, 0.91 at 3).
# * The state box is the operating window (T in 342..358 K, c in 0.35..0.65 mol/L): the
#   constants L_w are suprema over the whole box, at its corner (c_max, T_max), which is a
#   runaway combination; a narrower box lowers L_w by ~40 %.
name: cstr
description: Exothermic CSTR (Seborg/Henson) with an uncertain pre-exponential factor

states:
  - {name: c, unit: mol/L, description: concentration of A in the reactor}
  - {name: th, unit: 10 K, description: scaled reactor temperature (T - 350 K)/10 K}
inputs:
  - {name: u, unit: 10 K, description: scaled coolant temperature (Tc - 300 K)/10 K}
  - {name: D, unit: 1/min, description: dilution rate q/V (feed flow over reactor volume)}
perturbations:
  - {name: w, unit: "1", bound: 0.05, description: relative deviation of k0 (k0 (1 + w))}
outputs:
  - {name: yT, unit: K, expr: T0 + dT*th}
  - {name: yc, unit: mol/L, expr: c}

parameters:
  Caf: 1.0          # feed concentration, mol/L
  Tf: 350.0         # feed temperature, K
  k0: 7.2e10        # pre-exponential factor, 1/min
  EoR: 8750.0       # E/R, K
  beta: 209.205     # -dH/(rho Cp), K L/mol
  gamma: 2.09205    # UA/(V rho Cp), 1/min
  T0: 350.0         # reference temperature of the scaling, K
  Tc0: 300.0        # reference coolant temperature of the scaling, K
  dT: 10.0          # temperature scale, K

definitions:
  TK: T0 + dT*th
  TcK: Tc0 + dT*u
  rate: k0*(1 + w)*exp(-EoR/TK)*c

dynamics:
  type: continuous
  integrator: rk4
  Ts: 0.02
  time_unit: min
  substeps: 1
  rhs:
    c: D*(Caf - c) - rate
    th: (D*(Tf - TK) + beta*rate + gamma*(TcK - TK))/dT

# X: c in [0.35, 0.65] mol/L, T in [342, 358] K; U: Tc in [270, 330] K, q in [30, 190] L/min.
constraints:
  x: {min: [0.35, -0.8], max: [0.65, 0.8]}
  u: {min: [-3.0, 0.3], max: [3.0, 1.9]}

mpc:
  horizon: 3
  Q: [10, 10]
  R: [0.01, 0.01]
  T: [100, 10000]

# Closed form of the nominal equilibrium for a steady output (yT, yc): from dc/dt = 0,
# D = k(yT) yc/(Caf - yc); then dT/dt = 0 gives Tc.
steady_state:
  definitions:
    ks: k0*exp(-EoR/yT)
    Ds: ks*yc/(Caf - yc)
  x:
    c: yc
    th: (yT - T0)/dT
  u:
    u: (yT - (Ds*(Tf - yT) + beta*ks*yc)/gamma - Tc0)/dT
    D: Ds

design:
  lipschitz: {method: certified, grid: 4, random: 200000, seed: 0, margin: 0.01, local_starts: 3}
  terminal: {zeta: [0.14, 0.16, 0.12], lmi_grid: 9, check_grid: 31, lmi_slack: 0.1}
  setpoints:
    region: {min: [342.5, 0.36], max: [357.5, 0.64]}
    epsilon: 0.001
    grid: 61
    keep_area: 0.5

# Start off-target at (347 K, 0.55 mol/L); the third target (358 K, 0.60 mol/L) is not
# admissible (it would need Tc ~ 263 K and q ~ 260 L/min): the output settles at the closest
# point of Y_t in the T-norm. k0 is 3 % above nominal in this run.
scenario:
  x0: [0.55, -0.3]
  setpoints:
    - {y: [350.0, 0.50], steps: 75}
    - {y: [354.0, 0.45], steps: 75}
    - {y: [358.0, 0.60], steps: 75}
    - {y: [346.0, 0.58], steps: 75}
  w: [0.03]
