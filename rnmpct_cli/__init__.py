"""rnmpct: robust nonlinear MPC for tracking (Polver, Limon, Previdi, Ferramosca).

The offline design (Lipschitz constants, tubes, terminal ingredients, feasible setpoints)
and the online controller of the robust MPC for tracking of perturbed nonlinear systems.
``../shared/DESIGN.md`` fixes the mathematics; module docstrings cite the equations.
"""

__version__ = "0.1.0"
