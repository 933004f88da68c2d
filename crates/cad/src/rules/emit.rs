//! Emitters: evaluated [`MeshSettings`] applied to a list of labelled CAD surfaces, written
//! as `mesh_settings.json` and `mesh_settings.csv` (every setting per surface, with units),
//! a Pointwise Glyph script (`pointwise.glf`) and a Gmsh script (`gmsh.geo`).
//!
//! Conventions shared by both scripts: IGES surface i (in file order) is labelled surface
//! i; a relative IGES path is resolved against the script's own folder; sizes are in the
//! aircraft's physical scale (metres), so the IGES geometry must be too.

use super::db::{Key, MeshSettings, Part, PartSettings, SurfaceCells, VolumeCells};
use super::RulesError;
use indexmap::IndexMap;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The decisions a CAD surface's label can come from.
pub const DECISIONS: [&str; 3] = ["majority", "conservative", "given"];

/// One CAD surface and the part it was labelled with.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SurfaceLabel {
    /// The surface's name, e.g. "S12".
    pub id: String,
    /// The geom (component) it came from.
    pub source_geom: String,
    /// fuselage | wing | stabilizer | engine
    pub part: String,
    /// How the label was decided: majority | conservative | given.
    pub decision: String,
}

/// The emitters' input: labelled surfaces, the IGES file holding them (surface i of the
/// file is `surfaces[i]`) and the aircraft's physical length.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelledCad {
    pub surfaces: Vec<SurfaceLabel>,
    /// Written into the scripts as given; relative paths are relative to the output folder.
    pub iges: PathBuf,
    pub length_m: f64,
}

/// Paths of the files [`emit`] wrote.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EmittedFiles {
    pub json: PathBuf,
    pub csv: PathBuf,
    pub glyph: PathBuf,
    pub gmsh: PathBuf,
}

/// One surface resolved against the settings.
struct Row<'a> {
    index: usize,
    label: &'a SurfaceLabel,
    part: Part,
    settings: &'a PartSettings,
}

/// Checks the labels and pairs each surface with its part's settings.
fn rows<'a>(s: &'a MeshSettings, cad: &'a LabelledCad) -> Result<Vec<Row<'a>>, RulesError> {
    if cad.surfaces.is_empty() {
        return Err(RulesError::Labels("no labelled surfaces: nothing to emit".into()));
    }
    // Settings are in physical scale: they must have been evaluated for this aircraft.
    if (cad.length_m - s.flow.length_m).abs() > 1e-9 * cad.length_m.abs().max(1.0) {
        return Err(RulesError::Labels(format!(
            "the aircraft is {} m long but the settings were evaluated for {} m",
            cad.length_m, s.flow.length_m
        )));
    }
    let mut out = vec![];
    for (index, label) in cad.surfaces.iter().enumerate() {
        let at = format!("surface {index} (`{}`)", label.id);
        if label.id.trim().is_empty() {
            return Err(RulesError::Labels(format!("surface {index}: empty id")));
        }
        if let Some(j) = cad.surfaces[..index].iter().position(|o| o.id == label.id) {
            return Err(RulesError::Labels(format!("{at}: the id is also surface {j}'s")));
        }
        let part = Part::parse(&label.part).map_err(|m| RulesError::Labels(format!("{at}: {m}")))?;
        if !DECISIONS.contains(&label.decision.as_str()) {
            let hint = hangar_util::suggest::did_you_mean(&label.decision, DECISIONS)
                .map(|h| format!(" (did you mean `{h}`?)"))
                .unwrap_or_default();
            return Err(RulesError::Labels(format!(
                "{at}: unknown decision `{}`{hint}; known: {}",
                label.decision,
                DECISIONS.join(", ")
            )));
        }
        out.push(Row { index, label, part, settings: s.part(part) });
    }
    Ok(out)
}

/// Writes all four files into `out_dir` (created if missing), each atomically.
pub fn emit(s: &MeshSettings, cad: &LabelledCad, out_dir: &Path) -> Result<EmittedFiles, RulesError> {
    let json = settings_json(s, cad)?;
    let csv = settings_csv(s, cad)?;
    let glyph = glyph_script(s, cad)?;
    let gmsh = gmsh_script(s, cad)?;
    std::fs::create_dir_all(out_dir).map_err(|e| RulesError::Io { path: out_dir.display().to_string(), source: e })?;
    let files = EmittedFiles {
        json: out_dir.join("mesh_settings.json"),
        csv: out_dir.join("mesh_settings.csv"),
        glyph: out_dir.join("pointwise.glf"),
        gmsh: out_dir.join("gmsh.geo"),
    };
    write_atomic(&files.json, json.as_bytes())?;
    write_atomic(&files.csv, csv.as_bytes())?;
    write_atomic(&files.glyph, glyph.as_bytes())?;
    write_atomic(&files.gmsh, gmsh.as_bytes())?;
    Ok(files)
}

/// Writes `bytes` to `path` whole (`hangar_util::atomic::write`).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), RulesError> {
    hangar_util::atomic::write(path, bytes).map_err(|e| RulesError::Io { path: path.display().to_string(), source: e })
}

/// A number with its unit ("1": dimensionless), as the JSON file writes every quantity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Quantity {
    pub value: f64,
    pub unit: &'static str,
}

fn q(value: f64, unit: &'static str) -> Quantity {
    Quantity { value, unit }
}

#[derive(Serialize)]
struct PartDoc {
    edge_length: Quantity,
    surface_cells: &'static str,
    volume_cells: &'static str,
    initial_wall_spacing: Quantity,
    growth_rate: Quantity,
    collision_buffer: Quantity,
}

impl PartDoc {
    fn of(p: &PartSettings) -> PartDoc {
        PartDoc {
            edge_length: q(p.edge_length, Key::EdgeLength.unit()),
            surface_cells: p.surface_cells.name(),
            volume_cells: p.volume_cells.name(),
            initial_wall_spacing: q(p.initial_wall_spacing, Key::InitialWallSpacing.unit()),
            growth_rate: q(p.growth_rate, Key::GrowthRate.unit()),
            collision_buffer: q(p.collision_buffer, Key::CollisionBuffer.unit()),
        }
    }
}

#[derive(Serialize)]
struct FlowDoc {
    mach: Quantity,
    altitude_m: Quantity,
    length_m: Quantity,
    yplus: Quantity,
    atmosphere: &'static str,
}

#[derive(Serialize)]
struct SurfaceDoc<'a> {
    index: usize,
    id: &'a str,
    source_geom: &'a str,
    part: Part,
    decision: &'a str,
    /// 0 for the part needing the finest mesh.
    refinement_rank: usize,
    settings: PartDoc,
}

/// `mesh_settings.json`, in the order a reader wants: header first, then the surfaces.
#[derive(Serialize)]
struct SettingsDoc<'a> {
    format: &'static str,
    rule_set: &'a super::db::RuleSetInfo,
    flow: FlowDoc,
    derived: IndexMap<&'static str, Quantity>,
    skin_friction: &'static str,
    vars: &'a IndexMap<String, f64>,
    refinement_order: &'a [Part],
    parts: IndexMap<Part, PartDoc>,
    iges: String,
    surfaces: Vec<SurfaceDoc<'a>>,
}

/// The text of `mesh_settings.json`: a header (rule set, flow condition, derived
/// quantities, per-part settings, every number with its unit) and one entry per surface.
pub fn settings_json(s: &MeshSettings, cad: &LabelledCad) -> Result<String, RulesError> {
    let rows = rows(s, cad)?;
    let f = &s.flow;
    let doc = SettingsDoc {
        format: "hangar-mesh-settings/1",
        rule_set: &s.rule_set,
        flow: FlowDoc {
            mach: q(f.mach, "1"),
            altitude_m: q(f.altitude_m, "m"),
            length_m: q(f.length_m, "m"),
            yplus: q(f.yplus, "1"),
            atmosphere: "ISA",
        },
        derived: s.derived.entries().iter().map(|(n, v, u)| (*n, q(*v, u))).collect(),
        skin_friction: "Schlichting turbulent flat plate: Cf = (2 log10(Re) - 0.65)^-2.3, Re on length_m",
        vars: &s.vars,
        refinement_order: &s.refinement_order,
        parts: s.parts.iter().map(|(p, ps)| (*p, PartDoc::of(ps))).collect(),
        iges: cad.iges.display().to_string(),
        surfaces: rows
            .iter()
            .map(|r| SurfaceDoc {
                index: r.index,
                id: &r.label.id,
                source_geom: &r.label.source_geom,
                part: r.part,
                decision: &r.label.decision,
                refinement_rank: s.rank(r.part),
                settings: PartDoc::of(r.settings),
            })
            .collect(),
    };
    let mut text = serde_json::to_string_pretty(&doc)
        .map_err(|e| RulesError::Labels(format!("cannot write the settings as JSON: {e}")))?;
    text.push('\n');
    Ok(text)
}

/// Header of `mesh_settings.csv`; units are in the column names.
pub const CSV_COLUMNS: [&str; 12] = [
    "index",
    "id",
    "source_geom",
    "part",
    "decision",
    "refinement_rank",
    "edge_length_m",
    "surface_cells",
    "volume_cells",
    "initial_wall_spacing_m",
    "growth_rate",
    "collision_buffer",
];

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The content of `mesh_settings.csv`: one row per surface (RFC 4180 quoting).
pub fn settings_csv(s: &MeshSettings, cad: &LabelledCad) -> Result<String, RulesError> {
    let mut out = CSV_COLUMNS.join(",");
    out.push('\n');
    for r in rows(s, cad)? {
        let p = r.settings;
        let fields = [
            r.index.to_string(),
            csv_field(&r.label.id),
            csv_field(&r.label.source_geom),
            r.part.name().to_string(),
            csv_field(&r.label.decision),
            s.rank(r.part).to_string(),
            num(p.edge_length),
            p.surface_cells.name().to_string(),
            p.volume_cells.name().to_string(),
            num(p.initial_wall_spacing),
            num(p.growth_rate),
            num(p.collision_buffer),
        ];
        out.push_str(&fields.join(","));
        out.push('\n');
    }
    Ok(out)
}

/// A number as both Tcl and Gmsh read it back exactly: shortest round-trip digits,
/// exponent form for very small or large magnitudes.
fn num(v: f64) -> String {
    if v != 0.0 && (v.abs() < 1e-3 || v.abs() >= 1e7) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// Text safe inside a one-line script comment: no line breaks, no trailing backslash (a
/// Tcl line continuation) and no braces (which would confuse Tcl's brace matching).
fn comment(s: &str) -> String {
    let t: String = s
        .chars()
        .map(|c| match c {
            '{' => '(',
            '}' => ')',
            c if c.is_control() => ' ',
            c => c,
        })
        .collect();
    t.trim_end_matches('\\').to_string()
}

/// A Tcl list element that reads back as `s` exactly (backslash-escaped specials).
fn tcl_word(s: &str) -> String {
    if s.is_empty() {
        return "{}".into();
    }
    let mut out = String::new();
    for c in s.chars() {
        match c {
            '\n' => out.push_str("\\n"),
            '\t' => out.push_str("\\t"),
            '\r' => out.push_str("\\r"),
            c if c.is_ascii_alphanumeric() || "_-.:/+=@%,".contains(c) => out.push(c),
            c if c.is_ascii() => {
                out.push('\\');
                out.push(c);
            }
            c => out.push(c),
        }
    }
    out
}

/// Parts present in the labels, coarsest first, each with its surfaces. Coarsest first so
/// that where parts share an edge the finer part's sizes are applied last and win.
fn groups<'a>(s: &MeshSettings, rows: &'a [Row<'a>]) -> Vec<(Part, Vec<&'a Row<'a>>)> {
    s.refinement_order
        .iter()
        .rev()
        .map(|p| (*p, rows.iter().filter(|r| r.part == *p).collect::<Vec<_>>()))
        .filter(|(_, rs)| !rs.is_empty())
        .collect()
}

fn header_lines(s: &MeshSettings) -> Vec<String> {
    let d = &s.derived;
    vec![
        format!(
            "Rule set `{}` ({}): solver {}, model {}{}.",
            s.rule_set.name,
            s.rule_set.file,
            s.rule_set.solver,
            s.rule_set.model,
            s.rule_set.simulation.as_ref().map(|x| format!(", {x}")).unwrap_or_default()
        ),
        format!(
            "Flow: Mach {} at {} m (ISA), reference length {} m, target y+ {}.",
            s.flow.mach, s.flow.altitude_m, s.flow.length_m, s.flow.yplus
        ),
        format!(
            "Derived: U {:.2} m/s, Re {:.4e}, rho {:.4} kg/m^3, mu {:.4e} Pa s, a {:.2} m/s, Cf {:.4e}.",
            d.velocity, d.reynolds, d.rho, d.mu, d.a, d.cf
        ),
        "Sizes are in the aircraft's physical scale (metres); the IGES geometry must be too.".into(),
    ]
}

fn iso_cell_type(c: SurfaceCells) -> &'static str {
    match c {
        SurfaceCells::QuadDominant => "TriangleQuad",
        SurfaceCells::Triangle => "Triangle",
    }
}

fn trex_cell_type(c: VolumeCells) -> &'static str {
    match c {
        VolumeCells::HexDominant => "AllAndConvertWallDoms",
        VolumeCells::Tetrahedral => "TetPyramid",
    }
}

/// A Pointwise Glyph (Tcl) script: imports the IGES file, checks it holds one surface per
/// label, meshes each part's surfaces with the part's edge length and cell type, and
/// prepares per-part T-Rex wall conditions with the initial wall spacing.
pub fn glyph_script(s: &MeshSettings, cad: &LabelledCad) -> Result<String, RulesError> {
    let rows = rows(s, cad)?;
    let groups = groups(s, &rows);
    let mut o = String::new();
    let mut line = |t: &str| {
        o.push_str(t);
        o.push('\n');
    };
    line("# Pointwise Glyph script written by hangar.");
    line("#");
    line("# UNTESTED AGAINST POINTWISE ITSELF: it follows the Glyph API (PWI_Glyph 2.x) as documented,");
    line("# and hangar's tests only check that it is well-formed Tcl and runs against stand-ins.");
    line("#");
    for h in header_lines(s) {
        line(&format!("# {}", comment(&h)));
    }
    line("#");
    line("# Surfaces are meshed per part, coarsest part first, so the finest part's connector spacing");
    line("# is applied last on edges that parts share. Growth rate and collision buffer are block");
    line("# attributes in Pointwise: after building the farfield and the unstructured block, call");
    line("#     hangarApplyVolumeSettings $block");
    line("# to attach the wall conditions and set them (the smallest growth rate and the largest");
    line("# collision buffer of the parts, the conservative choice when parts differ).");
    line("");
    line("package require PWI_Glyph 2.4");
    line("");
    line("set hangarDir [file dirname [info script]]");
    line(&format!("set hangarIges [file join $hangarDir {}]", tcl_word(&cad.iges.display().to_string())));
    line("");
    line("# part  edge_length_m  iso_cell_type  initial_wall_spacing_m  growth_rate  collision_buffer  trex_cell_type");
    line("set hangarParts {");
    for (p, _) in &groups {
        let ps = s.part(*p);
        line(&format!(
            "    {{{} {} {} {} {} {} {}}}",
            p.name(),
            num(ps.edge_length),
            iso_cell_type(ps.surface_cells),
            num(ps.initial_wall_spacing),
            num(ps.growth_rate),
            num(ps.collision_buffer),
            trex_cell_type(ps.volume_cells)
        ));
    }
    line("}");
    line("");
    line("# IGES surface index (file order)  id  part  decision");
    line("set hangarSurfaces {");
    for r in &rows {
        line(&format!(
            "    {{{} {} {} {}}}",
            r.index,
            tcl_word(&r.label.id),
            r.part.name(),
            tcl_word(&r.label.decision)
        ));
    }
    line("}");
    line(GLYPH_BODY);
    Ok(o)
}

const GLYPH_BODY: &str = r#"
proc hangarConnectorsOf {dom} {
    set cons {}
    for {set e 1} {$e <= [$dom getEdgeCount]} {incr e} {
        set edge [$dom getEdge $e]
        for {set c 1} {$c <= [$edge getConnectorCount]} {incr c} {
            lappend cons [$edge getConnector $c]
        }
    }
    return [lsort -unique $cons]
}

proc hangarApplyVolumeSettings {block} {
    global hangarParts hangarDomains hangarWall
    set growth {}
    set buffer {}
    set cellType TetPyramid
    foreach part $hangarParts {
        lassign $part name h iso ds gr cb trex
        lappend growth $gr
        lappend buffer $cb
        if {$trex ne "TetPyramid"} { set cellType $trex }
        foreach dom $hangarDomains($name) {
            $hangarWall($name) apply [list $block $dom]
        }
    }
    $block setUnstructuredSolverAttribute TRexGrowthRate [tcl::mathfunc::min {*}$growth]
    $block setUnstructuredSolverAttribute TRexCollisionBuffer [tcl::mathfunc::max {*}$buffer]
    $block setUnstructuredSolverAttribute TRexCellType $cellType
}

pw::Application reset
pw::Application setGridPreference Unstructured

set importer [pw::Application begin DatabaseImport]
$importer initialize -strict -type Automatic $hangarIges
$importer setAttribute FileUnits Meters
$importer read
$importer convert
$importer end

set hangarDb {}
foreach entity [pw::Database getAll] {
    if {[$entity isSurface]} {
        lappend hangarDb $entity
    }
}
if {[llength $hangarDb] != [llength $hangarSurfaces]} {
    error "hangar: $hangarIges holds [llength $hangarDb] surfaces, the labels [llength $hangarSurfaces]"
}

foreach part $hangarParts {
    lassign $part name h iso ds gr cb trex
    set entities {}
    foreach surface $hangarSurfaces {
        lassign $surface index id surfacePart decision
        if {$surfacePart eq $name} {
            lappend entities [lindex $hangarDb $index]
        }
    }
    pw::Connector setCalculateDimensionMethod Spacing
    pw::Connector setCalculateDimensionSpacing $h
    set doms [pw::DomainUnstructured createOnDatabase -joinConnectors 0 -reject unused $entities]
    foreach dom $doms {
        foreach con [hangarConnectorsOf $dom] {
            $con setDimensionFromSpacing $h
        }
        $dom setUnstructuredSolverAttribute IsoCellType $iso
        $dom setUnstructuredSolverAttribute EdgeMaximumLength $h
    }
    set hangarDomains($name) $doms
    set wall [pw::TRexCondition create]
    $wall setName "hangar-$name"
    $wall setConditionType Wall
    $wall setValue $ds
    set hangarWall($name) $wall
    puts "hangar: $name: [llength $entities] surface(s), edge length $h m, first cell $ds m"
}"#;

/// A Gmsh `.geo` script: merges the IGES file with the OpenCASCADE kernel and sets a mesh
/// size on the points of every surface (coarsest part first, so shared points keep the
/// finer size), with one physical surface group per part.
pub fn gmsh_script(s: &MeshSettings, cad: &LabelledCad) -> Result<String, RulesError> {
    let rows = rows(s, cad)?;
    let groups = groups(s, &rows);
    let iges = cad.iges.display().to_string();
    if iges.contains(['"', '\n', '\r']) {
        return Err(RulesError::Labels(format!("IGES path `{iges}` cannot be written in a Gmsh string")));
    }
    let sizes: Vec<f64> = groups.iter().map(|(p, _)| s.part(*p).edge_length).collect();
    let h_min = sizes.iter().copied().fold(f64::INFINITY, f64::min);
    let h_max = sizes.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut o = String::new();
    let mut line = |t: &str| {
        o.push_str(t);
        o.push('\n');
    };
    line("// Gmsh script written by hangar.");
    for h in header_lines(s) {
        line(&format!("// {}", comment(&h)));
    }
    line("// Gmsh surface i + 1 is IGES surface i (the OpenCASCADE importer keeps file order).");
    line("// Initial wall spacing, growth rate and collision buffer are listed per part for the volume");
    line("// mesher; this script sets surface sizes and cell types only.");
    line("");
    line("SetFactory(\"OpenCASCADE\");");
    // OpenCASCADE converts IGES to millimetres on import (Geometry.OCCTargetUnit is not
    // honoured by every gmsh build): scale back to the file's metres.
    line("Geometry.OCCScaling = 0.001;");
    line(&format!("Merge \"{iges}\";"));
    line("");
    line("Mesh.MeshSizeFromPoints = 1;");
    line("Mesh.MeshSizeFromCurvature = 0;");
    line("Mesh.MeshSizeExtendFromBoundary = 1;");
    line(&format!("Mesh.MeshSizeMin = {};", num(h_min)));
    line(&format!("Mesh.MeshSizeMax = {};", num(h_max)));
    if groups.iter().any(|(p, _)| s.part(*p).surface_cells == SurfaceCells::QuadDominant) {
        // Quad-dominant parts are recombined only on request: gmsh 4.15's recombination
        // crashes on the collapsed-edge cap patches of the CAD export (seen in tests).
        line("recombine = 0; // set to 1 for quad-dominant surface meshes where the rules ask for them");
        line("If (recombine)");
        line("  Mesh.Algorithm = 8; // Frontal-Delaunay for quads");
        line("EndIf");
    }
    for (p, rs) in &groups {
        let ps = s.part(*p);
        line("");
        line(&format!(
            "// {}: edge length {} m, {} surface cells; volume: {}, first cell {} m, growth {}, collision buffer {}",
            p.name(),
            num(ps.edge_length),
            ps.surface_cells.name(),
            ps.volume_cells.name(),
            num(ps.initial_wall_spacing),
            num(ps.growth_rate),
            num(ps.collision_buffer)
        ));
        for r in rs {
            line(&format!(
                "MeshSize{{ PointsOf{{ Surface{{{}}}; }} }} = {}; // {} ({}, {})",
                r.index + 1,
                num(ps.edge_length),
                comment(&r.label.id),
                comment(&r.label.source_geom),
                comment(&r.label.decision)
            ));
        }
        let tags: Vec<String> = rs.iter().map(|r| (r.index + 1).to_string()).collect();
        if ps.surface_cells == SurfaceCells::QuadDominant {
            line(&format!("If (recombine) Recombine Surface{{{}}}; EndIf", tags.join(", ")));
        }
        line(&format!("Physical Surface(\"{}\", {}) = {{{}}};", p.name(), s.rank(*p) + 1, tags.join(", ")));
    }
    Ok(o)
}

#[cfg(test)]
#[path = "emit_tests.rs"]
mod tests;
