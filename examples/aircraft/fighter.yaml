# A single-seat fighter with twin canted vertical tails, in Hangar's aircraft format.
name: fighter
geoms:
  - name: fuselage
    type: Fuselage
    part: fuselage
    sets: [0]
    params: { Design: { Length: 17 } }
    xsecs:
      - { curve: point, XSec: { XLocPercent: 0 }, tangent: { angle: 60, strength: 0.6 } }
      - { curve: ellipse, XSec: { XLocPercent: 0.18, ZLocPercent: 0.01 }, XSecCurve: { Ellipse_Width: 1.1, Ellipse_Height: 1.2 } }
      - { curve: rounded_rectangle, XSec: { XLocPercent: 0.40 }, XSecCurve: { RoundedRect_Width: 2.6, RoundedRect_Height: 1.5, RoundRect_Keystone: 0.45, RoundRectXSec_Radius: 0.35, RoundedRect_RadiusSymmetryType: 3 }, tangent: { angle: 0 } }
      - { curve: rounded_rectangle, XSec: { XLocPercent: 0.80 }, XSecCurve: { RoundedRect_Width: 2.4, RoundedRect_Height: 1.3, RoundRect_Keystone: 0.5, RoundRectXSec_Radius: 0.3, RoundedRect_RadiusSymmetryType: 3 }, tangent: { angle: 0 } }
      - { curve: circle, XSec: { XLocPercent: 1.0 }, XSecCurve: { Circle_Diameter: 1.0 }, tangent: { angle: -5 } }
  - name: canopy
    type: Pod
    part: fuselage
    sets: [1]
    params:
      XForm: { X_Rel_Location: 2.6, Z_Rel_Location: 0.45 }
      Design: { Length: 4.0, FineRatio: 8.0 }
  - name: wing
    type: Wing
    part: wing
    sets: [2]
    sym: xz
    params: { XForm: { X_Rel_Location: 7.2, Z_Rel_Location: -0.1 } }
    xsecs:
      - { curve: naca4, XSec: { Tip_Chord: 5.6 }, XSecCurve: { ThickChord: 0.05 } }
      - { curve: naca4, XSec: { Span: 4.8, Root_Chord: 5.6, Tip_Chord: 1.2, Sweep: 42, Dihedral: -2 }, XSecCurve: { ThickChord: 0.04 } }
  - name: horizontal stabilizer
    type: Wing
    part: stabilizer
    sets: [3]
    sym: xz
    params: { XForm: { X_Rel_Location: 14.4, Y_Rel_Location: 0.9 } }
    xsecs:
      - { curve: naca4, XSec: { Tip_Chord: 2.6 }, XSecCurve: { ThickChord: 0.05 } }
      - { curve: naca4, XSec: { Span: 2.4, Root_Chord: 2.6, Tip_Chord: 0.9, Sweep: 40 }, XSecCurve: { ThickChord: 0.04 } }
  - name: vertical tails
    type: Wing
    part: stabilizer
    sets: [4]
    sym: xz
    params: { XForm: { X_Rel_Location: 12.8, Y_Rel_Location: 1.0, Z_Rel_Location: 0.5, X_Rel_Rotation: 75 } }
    xsecs:
      - { curve: naca4, XSec: { Tip_Chord: 3.0 }, XSecCurve: { ThickChord: 0.05 } }
      - { curve: naca4, XSec: { Span: 2.8, Root_Chord: 3.0, Tip_Chord: 1.1, Sweep: 40 }, XSecCurve: { ThickChord: 0.04 } }
  - name: engine nozzles
    type: Custom
    script: Duct
    part: engine
    sets: [5]
    sym: xz
    params:
      XForm: { X_Rel_Location: 16.8, Y_Rel_Location: 0.55 }
      Design: { Width: 0.9, Height: 0.9, Chord: 1.2, ThickChord: 0.1, Camber: 0, CamberLoc: 0.4, Shape: 0 }
