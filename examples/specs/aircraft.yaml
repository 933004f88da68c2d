# Variant specs of the bundled aircraft: the reference's Data_Breakdown.json layout in
# YAML. Parts map user sets to part labels (the YAML aircraft also say `part:` directly);
# each parameter is drawn from normal(base, (hi - lo) / 6) clipped to Range.
- Model: airliner.yaml
  Parts: { Fuselage: [0], Wing: [1], Stabalizers: [2, 3], Engine: [4, 5] }
  Orientation: ["+z", "+x", "y"]
  Params:
    - { Geom: fuselage, GroupName: Design, Name: Length, Range: [33, 44] }
    - { Geom: fuselage, GroupName: XSecCurve_2, Name: Circle_Diameter, Range: [3.6, 4.4] }
    - { Geom: fuselage, GroupName: XSecCurve_3, Name: Circle_Diameter, Range: [3.6, 4.4] }
    - { Geom: wing, GroupName: XSec_1, Name: Sweep, Range: [20, 34] }
    - { Geom: wing, GroupName: XSec_2, Name: Span, Range: [9, 13] }
    - { Geom: wing, GroupName: XSec_2, Name: Tip_Chord, Range: [1.1, 2.0] }
    - { Geom: wing, GroupName: XSec_1, Name: Dihedral, Range: [3, 7] }
    - { Geom: horizontal tail, GroupName: XSec_1, Name: Span, Range: [5, 7.5] }
    - { Geom: vertical tail, GroupName: XSec_1, Name: Span, Range: [5.5, 7.5] }
    - { Geom: nacelle, GroupName: Design, Name: Chord, Range: [3.2, 4.4] }
- Model: fighter.yaml
  Parts: { Fuselage: [0, 1], Wing: [2], Stabalizers: [3, 4], Engine: [5] }
  Orientation: ["+z", "+x", "y"]
  Params:
    - { Geom: fuselage, GroupName: Design, Name: Length, Range: [15, 19] }
    - { Geom: fuselage, GroupName: XSecCurve_2, Name: RoundRect_Keystone, Range: [0.4, 0.55] }
    - { Geom: wing, GroupName: XSec_1, Name: Sweep, Range: [35, 50] }
    - { Geom: wing, GroupName: XSec_1, Name: Span, Range: [4, 5.6] }
    - { Geom: wing, GroupName: XSec_1, Name: Root_Chord, Range: [4.8, 6.4] }
    - { Geom: vertical tails, GroupName: XForm, Name: X_Rel_Rotation, Range: [65, 90] }
    - { Geom: horizontal stabilizer, GroupName: XSec_1, Name: Span, Range: [2.0, 2.8] }
- Model: turboprop.yaml
  Parts: { Fuselage: [0], Wing: [1], Stabalizers: [3, 4], Engine: [2] }
  Orientation: ["+z", "+x", "y"]
  Params:
    - { Geom: fuselage, GroupName: Design, Name: Length, Range: [19, 25] }
    - { Geom: wing, GroupName: XSec_2, Name: Span, Range: [7, 10] }
    - { Geom: wing, GroupName: XSec_2, Name: Tip_Chord, Range: [1.0, 1.6] }
    - { Geom: nacelle, GroupName: XForm, Name: Y_Rel_Location, Range: [3.8, 4.6] }
    - { Geom: horizontal tail, GroupName: XSec_1, Name: Span, Range: [3.2, 4.4] }
    - { Geom: vertical tail, GroupName: XSec_1, Name: Sweep, Range: [20, 40] }
- Model: canard.yaml
  Parts: { Fuselage: [0], Wing: [2], Stabalizers: [1, 3], Engine: [4] }
  Orientation: ["+z", "+x", "y"]
  Params:
    - { Geom: fuselage, GroupName: Design, Name: Length, Range: [12.5, 15.5] }
    - { Geom: canard, GroupName: XSec_1, Name: Span, Range: [2.0, 3.2] }
    - { Geom: main wing, GroupName: XSec_1, Name: Sweep, Range: [22, 38] }
    - { Geom: main wing, GroupName: XSec_1, Name: Span, Range: [5.2, 6.8] }
    - { Geom: engines, GroupName: Design, Name: Chord, Range: [1.8, 2.6] }
