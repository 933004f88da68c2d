//! The report's renders: true vs predicted parts of the held-out meshes a `predict` stage
//! labelled (read by an `evaluate`), and CAD surfaces by their voted label (`cadmap`),
//! each image a PNG beside the page that opens full size.

use super::html::{esc, pct};
use super::sections::{first_seeds, job_doc, job_heading, read_doc, SectionError, MESHES_PER_JOB};
use super::{Ctx, JobFiles};
use hangar_geometry::mesh::TriMesh;
use hangar_geometry::render::{render_views, write_png, Colouring, RenderOptions};
use hangar_geometry::variants::CadFile;
use hangar_stages::artefacts::{PredictSummary, SurfaceRow, SurfacesFile};
use hangar_util::part::Part;
use std::path::Path;

/// Class index per face for the legend `Part::NAMES + ["not a part"]`.
fn class_colouring(classes: Vec<u32>) -> Colouring {
    let mut labels: Vec<String> = Part::NAMES.iter().map(|c| c.to_string()).collect();
    labels.push("not a part".into());
    Colouring { face_colour: classes, labels }
}

fn render(ctx: &mut Ctx, mesh: &TriMesh, colours: &Colouring, title: &str, file: &str) -> Result<String, SectionError> {
    let opts = RenderOptions { width: 1040, height: 780, title: Some(title.to_string()) };
    let img = render_views(mesh, colours, &opts);
    let path = ctx.img_dir.join(file);
    write_png(&img, &path).map_err(|source| SectionError::Io { path: path.display().to_string(), source })?;
    ctx.images += 1;
    Ok(format!(
        "<figure><a href=\"img/{0}\" title=\"full size\"><img class=\"render\" src=\"img/{0}\" alt=\"{1}\"></a><figcaption>{1}</figcaption></figure>",
        esc(file),
        esc(title)
    ))
}

fn safe_name(s: &str) -> String {
    s.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '.' { c } else { '_' }).collect()
}

pub fn prediction_renders(ctx: &mut Ctx, jobs: &[&JobFiles]) -> String {
    if jobs.is_empty() {
        return String::new();
    }
    let mut s = String::from("<h2 id=\"renders\">Test meshes: true vs predicted part</h2>");
    let shown = first_seeds(&mut s, jobs);
    for job in &shown {
        job_heading(&mut s, job, shown.len());
        let Some((summary, sum)) = job_doc::<PredictSummary>(ctx, &mut s, job, "summary.json", "renders") else {
            continue;
        };
        let dir = Path::new(summary).parent().unwrap_or(Path::new(""));
        for m in sum.meshes.iter().take(MESHES_PER_JOB) {
            let (stem, mesh) = (m.stem.as_str(), m.mesh.as_str());
            match prediction_pair(ctx, &job.job, dir, stem, mesh) {
                Ok(h) => s += &h,
                Err(e) => s += &ctx.note(format!("renders of {stem}: {e}")),
            }
        }
    }
    s
}

fn prediction_pair(ctx: &mut Ctx, job: &str, dir: &Path, stem: &str, mesh: &str) -> Result<String, SectionError> {
    let tri = hangar_geometry::mesh::read_obj(&ctx.workspace.join(mesh))
        .map_err(|e| SectionError::Artefact(e.to_string()))?;
    let probs_rel = dir.join(format!("{stem}.probs.csv"));
    let probs = hangar_cad::conformal::read_probs_csv(&ctx.workspace.join(&probs_rel))
        .map_err(|e| SectionError::Artefact(e.to_string()))?;
    let labels_rel = dir.join(format!("{stem}.labels.csv"));
    let text = std::fs::read_to_string(ctx.workspace.join(&labels_rel))
        .map_err(|source| SectionError::Io { path: labels_rel.display().to_string(), source })?;
    let other = Part::NAMES.len() as u32;
    let truth: Vec<u32> = text
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.trim().parse::<i64>().ok().filter(|&c| c >= 0 && (c as u32) < other).map_or(other, |c| c as u32))
        .collect();
    if truth.len() != tri.triangles.len() || probs.len() != tri.triangles.len() {
        return Err(SectionError::Artefact(format!(
            "{mesh} has {} faces but {} labels and {} probability rows",
            tri.triangles.len(),
            truth.len(),
            probs.len()
        )));
    }
    let predicted: Vec<u32> =
        probs.iter().map(|r| (0..r.len()).fold(0, |b, c| if r[c] > r[b] { c } else { b }) as u32).collect();
    let correct = truth.iter().zip(&predicted).filter(|(t, p)| t == p).count();
    let base = safe_name(&format!("{job}-{stem}"));
    let mut s = format!(
        "<h3>{} <span class=\"meta\">{} faces, {} correct</span></h3>",
        esc(stem),
        tri.triangles.len(),
        pct(correct as f64 / tri.triangles.len().max(1) as f64)
    );
    s += &render(ctx, &tri, &class_colouring(truth), &format!("{stem}: true part"), &format!("{base}-true.png"))?;
    s += &render(
        ctx,
        &tri,
        &class_colouring(predicted),
        &format!("{stem}: predicted part"),
        &format!("{base}-predicted.png"),
    )?;
    Ok(s)
}

pub fn cad_renders(ctx: &mut Ctx, jobs: &[&JobFiles], all_files: &[&str]) -> String {
    if jobs.is_empty() {
        return String::new();
    }
    let mut s = String::from("<h2 id=\"cad\">CAD surfaces: true part vs voted label</h2>");
    let shown = first_seeds(&mut s, jobs);
    for job in &shown {
        job_heading(&mut s, job, shown.len());
        let files: Vec<&str> =
            job.outputs.iter().map(String::as_str).filter(|o| o.ends_with(".surfaces.json")).collect();
        for rel in files.into_iter().take(MESHES_PER_JOB) {
            match cad_pair(ctx, &job.job, rel, all_files) {
                Ok(h) => s += &h,
                Err(e) => s += &ctx.note(format!("CAD renders of {rel}: {e}")),
            }
        }
    }
    s
}

fn cad_pair(ctx: &mut Ctx, job: &str, rel: &str, all_files: &[&str]) -> Result<String, SectionError> {
    let votes: SurfacesFile = read_doc(ctx, rel)?;
    let variant = votes.variant.as_str();
    let cad_name = format!("{variant}.cad.json");
    let cad_rel = all_files
        .iter()
        .find(|f| Path::new(f).file_name().is_some_and(|n| n.to_string_lossy() == cad_name))
        .ok_or_else(|| SectionError::Artefact(format!("no job output named {cad_name}")))?;
    let cad: CadFile = read_doc(ctx, cad_rel)?;
    let class_of =
        |name: Option<&str>| -> u32 { name.and_then(Part::from_name).map_or(Part::ALL.len(), Part::index) as u32 };
    let by_id: std::collections::HashMap<&str, &SurfaceRow> =
        votes.surfaces.iter().map(|v| (v.id.as_str(), v)).collect();
    let mut mesh = TriMesh::default();
    let (mut truth, mut voted) = (vec![], vec![]);
    let mut counted = (0usize, 0usize);
    for surf in cad.surfaces {
        let (rows, cols) = (surf.rows, surf.cols);
        let grid = surf.grid;
        if rows < 2 || cols < 2 || grid.len() != rows * cols {
            continue;
        }
        let v = by_id.get(surf.id.as_str());
        let t = class_of(Some(&surf.part));
        // The conformal vote when there is one, else top-1.
        let decision = v.map(|v| v.conformal.as_ref().unwrap_or(&v.top1));
        let p = class_of(decision.and_then(|d| d.label.as_deref()));
        counted.0 += 1;
        counted.1 += usize::from(t == p);
        let base = mesh.positions.len() as u32;
        mesh.positions.extend(grid);
        for r in 0..rows - 1 {
            for c in 0..cols - 1 {
                let i = base + (r * cols + c) as u32;
                let (right, down) = (i + 1, i + cols as u32);
                for tri in [[i, down, down + 1], [i, down + 1, right]] {
                    mesh.triangles.push(tri);
                    mesh.face_group.push(0);
                    truth.push(t);
                    voted.push(p);
                }
            }
        }
    }
    if mesh.triangles.is_empty() {
        return Err(SectionError::Artefact(format!("{cad_rel}: no surface grids")));
    }
    mesh.groups.push("surfaces".into());
    let mesh_name = votes.mesh.as_str();
    let base = safe_name(&format!("{job}-{mesh_name}-cad"));
    let mut s = format!(
        "<h3>{} <span class=\"meta\">{} surfaces, {} labelled as their true part · votes from {}</span></h3>",
        esc(variant),
        counted.0,
        counted.1,
        esc(mesh_name)
    );
    s += &render(ctx, &mesh, &class_colouring(truth), &format!("{variant}: true part"), &format!("{base}-true.png"))?;
    s +=
        &render(ctx, &mesh, &class_colouring(voted), &format!("{variant}: voted label"), &format!("{base}-voted.png"))?;
    s += &format!("<p class=\"meta\">{} · {}</p>", ctx.link(rel), ctx.link(cad_rel));
    Ok(s)
}
