# A twin-engine narrow-body airliner in Hangar's aircraft format (see src/geom/yaml.rs).
name: airliner
geoms:
  - name: fuselage
    type: Fuselage
    part: fuselage
    sets: [0]
    params: { Design: { Length: 38 } }
    xsecs:
      - { curve: point, XSec: { XLocPercent: 0 }, tangent: { angle: 85, strength: 0.7 } }
      - { curve: ellipse, XSec: { XLocPercent: 0.06, ZLocPercent: 0.004 }, XSecCurve: { Ellipse_Width: 3.2, Ellipse_Height: 3.3 }, tangent: { angle: 12, strength: 0.6 } }
      - { curve: circle, XSec: { XLocPercent: 0.16 }, XSecCurve: { Circle_Diameter: 3.95 }, tangent: { angle: 0 } }
      - { curve: circle, XSec: { XLocPercent: 0.70 }, XSecCurve: { Circle_Diameter: 3.95 }, tangent: { angle: 0 } }
      - { curve: ellipse, XSec: { XLocPercent: 0.90, ZLocPercent: 0.02 }, XSecCurve: { Ellipse_Width: 1.6, Ellipse_Height: 2.0 }, tangent: { angle: -8, strength: 0.6 } }
      - { curve: point, XSec: { XLocPercent: 1, ZLocPercent: 0.035 }, tangent: { angle: -20, strength: 0.5 } }
  - name: wing
    type: Wing
    part: wing
    sets: [1]
    sym: xz
    params: { XForm: { X_Rel_Location: 12.5, Z_Rel_Location: -1.1 } }
    xsecs:
      - { curve: naca4, XSec: { Tip_Chord: 7.0 }, XSecCurve: { ThickChord: 0.15, Camber: 0.02, CamberLoc: 0.4 } }
      - { curve: naca4, XSec: { Span: 5.5, Root_Chord: 7.0, Tip_Chord: 4.2, Sweep: 27, Dihedral: 5 }, XSecCurve: { ThickChord: 0.13, Camber: 0.02, CamberLoc: 0.4 } }
      - { curve: naca4, XSec: { Span: 11.0, Root_Chord: 4.2, Tip_Chord: 1.5, Sweep: 27, Dihedral: 5, Twist: -3 }, XSecCurve: { ThickChord: 0.11, Camber: 0.02, CamberLoc: 0.4 } }
  - name: horizontal tail
    type: Wing
    part: stabilizer
    sets: [2]
    sym: xz
    params: { XForm: { X_Rel_Location: 32.0, Z_Rel_Location: 0.6 } }
    xsecs:
      - { curve: naca4, XSec: { Tip_Chord: 3.6 }, XSecCurve: { ThickChord: 0.1 } }
      - { curve: naca4, XSec: { Span: 6.2, Root_Chord: 3.6, Tip_Chord: 1.3, Sweep: 32, Dihedral: 6 }, XSecCurve: { ThickChord: 0.09 } }
  - name: vertical tail
    type: Wing
    part: stabilizer
    sets: [3]
    params: { XForm: { X_Rel_Location: 30.5, Z_Rel_Location: 1.4, X_Rel_Rotation: 90 } }
    xsecs:
      - { curve: naca4, XSec: { Tip_Chord: 5.5 }, XSecCurve: { ThickChord: 0.11 } }
      - { curve: naca4, XSec: { Span: 6.5, Root_Chord: 5.5, Tip_Chord: 1.9, Sweep: 38 }, XSecCurve: { ThickChord: 0.1 } }
  - name: nacelle
    type: Custom
    script: Duct
    part: engine
    sets: [4]
    sym: xz
    params:
      XForm: { X_Rel_Location: 13.4, Y_Rel_Location: 5.8, Z_Rel_Location: -2.3 }
      Design: { Width: 2.1, Height: 2.1, Chord: 3.8, ThickChord: 0.12, Camber: 0.0, CamberLoc: 0.4, Shape: 0 }
  - name: engine core
    type: Pod
    part: engine
    sets: [5]
    sym: xz
    params:
      XForm: { X_Rel_Location: 12.3, Y_Rel_Location: 5.8, Z_Rel_Location: -2.3 }
      Design: { Length: 5.2, FineRatio: 7.0 }
