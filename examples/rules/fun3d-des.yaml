# The paper's expert rules (Heyrani Nobari et al., appendix: Pointwise settings), as one
# rule set: FUN3D, second-order time accurate, DES turbulence model, at sea level,
# Mach 0.65, angle of attack 0 deg, for aircraft scaled to 30 m length.
#
# What is the paper's and what is assumed here:
# - wing, stabilizer, fuselage: every number is the paper's (edge length 0.05 / 0.2 / 1.0 m,
#   quad-dominant surfaces, hex-dominant volumes grown from the surface cells, initial
#   wall spacing 4.7e-6 m, growth rate 1.1, collision buffer 2.0) and so is the refinement
#   order wing > stabilizer > fuselage.
# - engine: ASSUMED. The paper gives no engine rule. Nacelle lips and inlets curve about as
#   tightly as the stabilizer's leading edges, so the engine takes the stabilizer's settings
#   and ranks between the stabilizer and the fuselage.
# - the condition range: ASSUMED. The paper gives one point; the set claims a narrow band
#   around it (Mach 0.55-0.75, sea level to 1000 m) where its fixed sizes still apply.
# - equations: edge lengths scale with the aircraft's length (the paper's are for 30 m,
#   so a 30 m aircraft gets exactly the paper's numbers). The paper's y+ rule ("if y+ > 1
#   decrease the initial wall spacing proportionally") is the factor `yplus` on the wall
#   spacing: the target y+ given when evaluating (1 by default) scales it proportionally.
#   For comparison, Schlichting's flat-plate correlation Cf = (2 log10(Re) - 0.65)^-2.3
#   (the built-in `cf`, Re on the 30 m length) puts y+ = 1 at about 2.4e-6 m here, i.e.
#   the paper's 4.7e-6 m is the same order (y+ about 2 by that estimate).
name: fun3d-des-sea-level
description: Paper case - FUN3D DES, sea level, Mach 0.65, AoA 0, 30 m aircraft
solver: fun3d
model: des
simulation: second-order time accurate
condition:
  mach: [0.55, 0.75]
  altitude_m: [0, 1000]
vars:
  scale: length_m / 30          # the paper's sizes are for a 30 m aircraft
refinement_order: [wing, stabilizer, engine, fuselage]   # finest first
parts:
  wing:
    edge_length: 0.05 * scale   # m (Pointwise: surface mesh dimension)
    surface_cells: quad_dominant
    volume_cells: hex_dominant
    initial_wall_spacing: 4.7e-6 * yplus   # m
    growth_rate: 1.1
    collision_buffer: 2.0
  stabilizer:
    edge_length: 0.2 * scale
    surface_cells: quad_dominant
    volume_cells: hex_dominant
    initial_wall_spacing: 4.7e-6 * yplus
    growth_rate: 1.1
    collision_buffer: 2.0
  engine:                       # ASSUMED: the stabilizer's settings (see above)
    edge_length: 0.2 * scale
    surface_cells: quad_dominant
    volume_cells: hex_dominant
    initial_wall_spacing: 4.7e-6 * yplus
    growth_rate: 1.1
    collision_buffer: 2.0
  fuselage:
    edge_length: 1.0 * scale
    surface_cells: quad_dominant
    volume_cells: hex_dominant
    initial_wall_spacing: 4.7e-6 * yplus
    growth_rate: 1.1
    collision_buffer: 2.0
