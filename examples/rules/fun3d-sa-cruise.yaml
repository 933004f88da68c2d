# Transonic cruise, steady RANS with the Spalart-Allmaras model. NOT from the paper: a
# plausible rule set so that selection among sets is meaningful. Sizes follow the paper's
# pattern, with a finer wing for the shocks of transonic flow and a slightly faster
# boundary-layer growth, usual for steady RANS.
#
# Initial wall spacing from the target y+ and Schlichting's turbulent flat-plate
# skin-friction correlation, Cf = (2 log10(Re) - 0.65)^-2.3 (the built-in `cf`, Re on the
# reference length): y = y+ nu / u_tau, u_tau = sqrt(tau_w / rho), tau_w = 0.5 Cf rho U^2,
# written out below so that the equation is visible in the rule itself.
name: fun3d-sa-cruise
description: Transonic cruise, steady RANS (Spalart-Allmaras), 9-13 km
solver: fun3d
model: sa
simulation: steady RANS
condition:
  mach: [0.7, 0.9]
  altitude_m: [9000, 13000]
vars:
  scale: length_m / 30
  u_friction: sqrt(0.5 * cf * velocity^2)      # = sqrt(tau_w / rho), m/s
  y_first: yplus * nu / u_friction              # m
refinement_order: [wing, stabilizer, engine, fuselage]
parts:
  wing:
    edge_length: 0.04 * scale
    surface_cells: quad_dominant
    volume_cells: hex_dominant
    initial_wall_spacing: y_first
    growth_rate: 1.2
    collision_buffer: 1.0
  stabilizer:
    edge_length: 0.15 * scale
    surface_cells: quad_dominant
    volume_cells: hex_dominant
    initial_wall_spacing: y_first
    growth_rate: 1.2
    collision_buffer: 1.0
  engine:                       # assumed, as in the paper's set: like the stabilizer
    edge_length: 0.15 * scale
    surface_cells: quad_dominant
    volume_cells: hex_dominant
    initial_wall_spacing: y_first
    growth_rate: 1.2
    collision_buffer: 1.0
  fuselage:
    edge_length: 0.8 * scale
    surface_cells: quad_dominant
    volume_cells: hex_dominant
    initial_wall_spacing: y_first
    growth_rate: 1.2
    collision_buffer: 1.0
