# A high-wing twin turboprop with nacelles and a T-tail, in Hangar's aircraft format.
name: turboprop
geoms:
  - name: fuselage
    type: Fuselage
    part: fuselage
    sets: [0]
    params: { Design: { Length: 22 } }
    xsecs:
      - { curve: point, XSec: { XLocPercent: 0, ZLocPercent: -0.01 }, tangent: { angle: 80, strength: 0.6 } }
      - { curve: ellipse, XSec: { XLocPercent: 0.10 }, XSecCurve: { Ellipse_Width: 2.4, Ellipse_Height: 2.5 }, tangent: { angle: 8 } }
      - { curve: ellipse, XSec: { XLocPercent: 0.25 }, XSecCurve: { Ellipse_Width: 2.7, Ellipse_Height: 2.8 }, tangent: { angle: 0 } }
      - { curve: ellipse, XSec: { XLocPercent: 0.65 }, XSecCurve: { Ellipse_Width: 2.7, Ellipse_Height: 2.8 }, tangent: { angle: 0 } }
      - { curve: ellipse, XSec: { XLocPercent: 0.92, ZLocPercent: 0.04 }, XSecCurve: { Ellipse_Width: 0.8, Ellipse_Height: 1.2 }, tangent: { angle: -6 } }
      - { curve: point, XSec: { XLocPercent: 1, ZLocPercent: 0.05 }, tangent: { angle: -15, strength: 0.5 } }
  - name: wing
    type: Wing
    part: wing
    sets: [1]
    sym: xz
    params: { XForm: { X_Rel_Location: 8.4, Z_Rel_Location: 1.35 } }
    xsecs:
      - { curve: naca4, XSec: { Tip_Chord: 2.6 }, XSecCurve: { ThickChord: 0.18, Camber: 0.02, CamberLoc: 0.4 } }
      - { curve: naca4, XSec: { Span: 5.0, Root_Chord: 2.6, Tip_Chord: 2.4, Sweep: 2, Dihedral: 1 }, XSecCurve: { ThickChord: 0.17, Camber: 0.02, CamberLoc: 0.4 } }
      - { curve: naca4, XSec: { Span: 8.5, Root_Chord: 2.4, Tip_Chord: 1.3, Sweep: 3, Dihedral: 2, Twist: -2 }, XSecCurve: { ThickChord: 0.13, Camber: 0.02, CamberLoc: 0.4 } }
  - name: nacelle
    type: Fuselage
    part: engine
    sets: [2]
    sym: xz
    params:
      XForm: { X_Rel_Location: 6.2, Y_Rel_Location: 4.2, Z_Rel_Location: 1.0 }
      Design: { Length: 5.6 }
    xsecs:
      - { curve: point, XSec: { XLocPercent: 0 }, tangent: { angle: 75, strength: 0.6 } }
      - { curve: ellipse, XSec: { XLocPercent: 0.2 }, XSecCurve: { Ellipse_Width: 1.1, Ellipse_Height: 1.4 }, tangent: { angle: 0 } }
      - { curve: ellipse, XSec: { XLocPercent: 0.7 }, XSecCurve: { Ellipse_Width: 1.1, Ellipse_Height: 1.4 }, tangent: { angle: 0 } }
      - { curve: point, XSec: { XLocPercent: 1 }, tangent: { angle: -20, strength: 0.6 } }
  - name: vertical tail
    type: Wing
    part: stabilizer
    sets: [3]
    params: { XForm: { X_Rel_Location: 18.0, Z_Rel_Location: 1.3, X_Rel_Rotation: 90 } }
    xsecs:
      - { curve: naca4, XSec: { Tip_Chord: 3.4 }, XSecCurve: { ThickChord: 0.12 } }
      - { curve: naca4, XSec: { Span: 3.6, Root_Chord: 3.4, Tip_Chord: 2.2, Sweep: 30 }, XSecCurve: { ThickChord: 0.12 } }
  - name: horizontal tail
    type: Wing
    part: stabilizer
    sets: [4]
    sym: xz
    params: { XForm: { X_Rel_Location: 20.1, Z_Rel_Location: 4.8 } }
    xsecs:
      - { curve: naca4, XSec: { Tip_Chord: 2.0 }, XSecCurve: { ThickChord: 0.1 } }
      - { curve: naca4, XSec: { Span: 3.8, Root_Chord: 2.0, Tip_Chord: 1.1, Sweep: 8 }, XSecCurve: { ThickChord: 0.1 } }
