# Take-off and landing, steady RANS with the Spalart-Allmaras model. NOT from the paper: a
# plausible rule set so that selection among sets is meaningful (it differs from the
# cruise set by Mach number and altitude, and restricts the Reynolds number too).
#
# Initial wall spacing: y = y+ nu / u_tau with the built-in friction velocity `u_tau`,
# from Schlichting's turbulent flat-plate correlation Cf = (2 log10(Re) - 0.65)^-2.3 on the
# reference length. Triangles on the fuselage, where isotropic cells are cheap and robust.
name: fun3d-sa-low-speed
description: Take-off / landing, steady RANS (Spalart-Allmaras), up to 3 km
solver: fun3d
model: sa
simulation: steady RANS
condition:
  mach: [0.15, 0.35]
  altitude_m: [0, 3000]
  reynolds: [1.0e7, 1.0e9]
vars:
  scale: length_m / 30
refinement_order: [wing, stabilizer, engine, fuselage]
parts:
  wing:
    edge_length: 0.05 * scale
    surface_cells: quad_dominant
    volume_cells: hex_dominant
    initial_wall_spacing: yplus * nu / u_tau
    growth_rate: 1.15
    collision_buffer: 1.0
  stabilizer:
    edge_length: 0.2 * scale
    surface_cells: quad_dominant
    volume_cells: hex_dominant
    initial_wall_spacing: yplus * nu / u_tau
    growth_rate: 1.15
    collision_buffer: 1.0
  engine:                       # assumed, as in the paper's set: like the stabilizer
    edge_length: 0.2 * scale
    surface_cells: quad_dominant
    volume_cells: hex_dominant
    initial_wall_spacing: yplus * nu / u_tau
    growth_rate: 1.15
    collision_buffer: 1.0
  fuselage:
    edge_length: 1.0 * scale
    surface_cells: triangle
    volume_cells: tetrahedral
    initial_wall_spacing: yplus * nu / u_tau
    growth_rate: 1.15
    collision_buffer: 1.0
