# A tailless canard business aircraft with winglets and rear-mounted engines.
name: canard
geoms:
  - name: fuselage
    type: Fuselage
    part: fuselage
    sets: [0]
    params: { Design: { Length: 14 } }
    xsecs:
      - { curve: point, XSec: { XLocPercent: 0 }, tangent: { angle: 70, strength: 0.6 } }
      - { curve: general_fuse, XSec: { XLocPercent: 0.2 }, XSecCurve: { Width: 1.6, Height: 1.8, MaxWidthLoc: -0.1 }, tangent: { angle: 6 } }
      - { curve: general_fuse, XSec: { XLocPercent: 0.55 }, XSecCurve: { Width: 1.9, Height: 2.0, MaxWidthLoc: 0.0 }, tangent: { angle: 0 } }
      - { curve: point, XSec: { XLocPercent: 1, ZLocPercent: 0.02 }, tangent: { angle: -18, strength: 0.6 } }
  - name: canard
    type: Wing
    part: stabilizer
    sets: [1]
    sym: xz
    params: { XForm: { X_Rel_Location: 2.6, Z_Rel_Location: 0.2 } }
    xsecs:
      - { curve: naca4, XSec: { Tip_Chord: 1.2 }, XSecCurve: { ThickChord: 0.1 } }
      - { curve: naca4, XSec: { Span: 2.6, Root_Chord: 1.2, Tip_Chord: 0.6, Sweep: 15, Dihedral: 4 }, XSecCurve: { ThickChord: 0.09 } }
  - name: main wing
    type: Wing
    part: wing
    sets: [2]
    sym: xz
    params: { XForm: { X_Rel_Location: 8.6, Z_Rel_Location: -0.4 } }
    xsecs:
      - { curve: naca4, XSec: { Tip_Chord: 3.6 }, XSecCurve: { ThickChord: 0.13, Camber: 0.02, CamberLoc: 0.4 } }
      - { curve: naca4, XSec: { Span: 6.0, Root_Chord: 3.6, Tip_Chord: 1.2, Sweep: 30, Dihedral: 3, Twist: -2 }, XSecCurve: { ThickChord: 0.11, Camber: 0.02, CamberLoc: 0.4 } }
  - name: winglets
    type: Wing
    part: stabilizer
    sets: [3]
    sym: xz
    params: { XForm: { X_Rel_Location: 12.25, Y_Rel_Location: 5.99, Z_Rel_Location: -0.08, X_Rel_Rotation: 80 } }
    xsecs:
      - { curve: naca4, XSec: { Tip_Chord: 1.2 }, XSecCurve: { ThickChord: 0.09 } }
      - { curve: naca4, XSec: { Span: 1.6, Root_Chord: 1.2, Tip_Chord: 0.5, Sweep: 40 }, XSecCurve: { ThickChord: 0.08 } }
  - name: engines
    type: Custom
    script: Duct
    part: engine
    sets: [4]
    sym: xz
    params:
      XForm: { X_Rel_Location: 11.0, Y_Rel_Location: 1.5, Z_Rel_Location: 0.5 }
      Design: { Width: 0.9, Height: 0.9, Chord: 2.2, ThickChord: 0.12, Camber: 0, CamberLoc: 0.4, Shape: 0 }
