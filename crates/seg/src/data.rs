//! The data set: labelled OBJ meshes as graphs, a prepared-graph cache, and the split by
//! base aircraft.
//!
//! A mesh's graph has its vertices as nodes (features: x, y, z in the unit box), its unique
//! undirected edges in both directions plus one self loop per node as directed edges
//! (sorted by destination, then source), and its faces with their labels
//! ([`super::class_of_group`]).
//!
//! Cache: with a cache directory, a prepared graph is stored as
//! `<cache>/<blake3 of the OBJ bytes>.graph.json` (the [`Graph`] serialised with serde) and
//! read back instead of re-parsing the OBJ.

use super::{class_of_group, Result, SegError};
use hangar_geometry::mesh::TriMesh;
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;
use std::path::Path;

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Graph {
    /// Where the mesh came from (as given).
    pub path: String,
    pub pos: Vec<[f32; 3]>,
    /// Directed edges `src[e] -> dst[e]`, self loops included, sorted by (dst, src).
    pub src: Vec<u32>,
    pub dst: Vec<u32>,
    pub faces: Vec<[u32; 3]>,
    /// Per face: class index, or -1.
    pub labels: Vec<i64>,
}

impl Graph {
    pub fn from_mesh(mesh: &TriMesh, path: &str) -> Graph {
        let n = mesh.positions.len();
        let mut und = BTreeSet::new();
        for t in &mesh.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                if a != b {
                    und.insert((a.min(b), a.max(b)));
                }
            }
        }
        let mut pairs: Vec<(u32, u32)> = Vec::with_capacity(2 * und.len() + n);
        for &(a, b) in &und {
            pairs.push((b, a));
            pairs.push((a, b));
        }
        for i in 0..n as u32 {
            pairs.push((i, i));
        }
        // (dst, src) order.
        pairs.sort_unstable();
        let labels = mesh
            .face_group
            .iter()
            .map(|&g| mesh.groups.get(g as usize).map(|s| class_of_group(s)).unwrap_or(-1))
            .collect();
        Graph {
            path: path.to_string(),
            pos: mesh.positions.iter().map(|p| [p[0] as f32, p[1] as f32, p[2] as f32]).collect(),
            dst: pairs.iter().map(|p| p.0).collect(),
            src: pairs.iter().map(|p| p.1).collect(),
            faces: mesh.triangles.clone(),
            labels,
        }
    }

    pub fn nodes(&self) -> usize {
        self.pos.len()
    }

    /// Faces with a part label.
    pub fn labelled_faces(&self) -> usize {
        self.labels.iter().filter(|&&l| l >= 0).count()
    }

    /// The file stem of the source mesh.
    pub fn stem(&self) -> String {
        Path::new(&self.path).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
    }
}

/// Reads a labelled OBJ as a graph, through the cache directory if one is given.
pub fn load_graph(path: &Path, cache: Option<&Path>) -> Result<Graph> {
    let shown = path.to_string_lossy().into_owned();
    let Some(cache) = cache else {
        let mesh = hangar_geometry::mesh::read_obj(path)?;
        return Ok(Graph::from_mesh(&mesh, &shown));
    };
    let bytes = std::fs::read(path).map_err(|e| SegError(format!("{shown}: {e}")))?;
    let key = blake3::hash(&bytes).to_hex().to_string();
    let file = cache.join(format!("{key}.graph.json"));
    if let Some(mut g) = std::fs::read(&file).ok().and_then(|b| serde_json::from_slice::<Graph>(&b).ok()) {
        g.path = shown;
        return Ok(g);
    }
    let mesh = hangar_geometry::mesh::read_obj(path)?;
    let g = Graph::from_mesh(&mesh, &shown);
    std::fs::create_dir_all(cache)?;
    hangar_util::atomic::write(&file, &serde_json::to_vec(&g)?)?;
    Ok(g)
}

/// A mesh's base aircraft: its file name's prefix before the last `-v<digit>` (so
/// `airliner-v003-r0.4.obj` and `airliner-v003.obj` are both `airliner`); the whole stem if
/// there is none.
pub fn base_of(path: &str) -> String {
    let stem = Path::new(path).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let b = stem.as_bytes();
    let mut cut = None;
    for i in 0..b.len().saturating_sub(2) {
        if b[i] == b'-' && b[i + 1] == b'v' && b[i + 2].is_ascii_digit() {
            cut = Some(i);
        }
    }
    match cut {
        Some(i) => stem[..i].to_string(),
        None => stem,
    }
}

/// The variant (CAD model) a possibly remeshed mesh stem comes from: the stem without its
/// remesh suffix `-r<percent>` (`airliner-v003-r0.4` and `airliner-v003` are both
/// `airliner-v003`). The one rule for it: the split keeps a variant's meshes together by
/// it, and cadmap finds a mesh's CAD file by it.
pub fn variant_of_stem(stem: &str) -> &str {
    match stem.rsplit_once("-r") {
        Some((head, pct)) if !pct.is_empty() && pct.chars().all(|c| c.is_ascii_digit() || c == '.') => head,
        _ => stem,
    }
}

/// [`variant_of_stem`] of a mesh file's stem.
pub fn variant_of(path: &str) -> String {
    let stem = Path::new(path).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    variant_of_stem(&stem).to_string()
}

/// Which meshes train, validate (the calibration set) and test.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Split {
    pub holdout: Vec<String>,
    pub train: Vec<String>,
    /// The calibration meshes: validation during training, calibration for conformal.
    pub val: Vec<String>,
    pub test: Vec<String>,
}

/// Splits by base aircraft: every mesh of a `holdout` base goes to the held-out side. Its
/// variants (a variant's meshes: the tessellation and its remeshes, which share one CAD
/// model) are shuffled by `seed` and cut into calibration (`round(fraction * n)` variants,
/// at least one, and at least one test variant when there are two or more) and test, so no
/// geometry is on both sides. Lists are sorted.
pub fn split(paths: &[String], holdout: &[String], calibration_fraction: f64, seed: u64) -> Result<Split> {
    if holdout.is_empty() {
        return Err(SegError("the split needs at least one held-out base aircraft".into()));
    }
    if !(0.0..=1.0).contains(&calibration_fraction) {
        return Err(SegError(format!("calibration_fraction must be in [0, 1], got {calibration_fraction}")));
    }
    let mut paths: Vec<String> = paths.to_vec();
    paths.sort();
    paths.dedup();
    let (mut held, train): (Vec<String>, Vec<String>) =
        paths.into_iter().partition(|p| holdout.iter().any(|h| *h == base_of(p)));
    for h in holdout {
        if !held.iter().any(|p| base_of(p) == *h) {
            let bases: BTreeSet<String> = train.iter().map(|p| base_of(p)).collect();
            return Err(SegError(format!(
                "held-out base `{h}` has no meshes (bases present: {})",
                bases.into_iter().collect::<Vec<_>>().join(", ")
            )));
        }
    }
    if train.is_empty() {
        return Err(SegError("every mesh is held out: nothing to train on".into()));
    }
    held.sort();
    let mut variants: Vec<String> = held.iter().map(|p| variant_of(p)).collect::<BTreeSet<_>>().into_iter().collect();
    super::rng::Rng::stream(seed, 2).shuffle(&mut variants);
    let n = variants.len();
    let mut n_cal = (calibration_fraction * n as f64).round() as usize;
    n_cal = n_cal.max(1);
    if n >= 2 {
        n_cal = n_cal.min(n - 1);
    }
    let cal: BTreeSet<&String> = variants[..n_cal].iter().collect();
    let (mut val, mut test): (Vec<String>, Vec<String>) = held.into_iter().partition(|p| cal.contains(&variant_of(p)));
    val.sort();
    test.sort();
    Ok(Split { holdout: holdout.to_vec(), train, val, test })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quad() -> TriMesh {
        TriMesh {
            positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
            face_group: vec![0, 1],
            groups: vec!["wing".into(), "pylon".into()],
        }
    }

    #[test]
    fn graph_edges_are_unique_both_ways_with_self_loops() {
        let g = Graph::from_mesh(&quad(), "x.obj");
        // 5 undirected edges -> 10 directed + 4 self loops.
        assert_eq!(g.src.len(), 14);
        let set: BTreeSet<(u32, u32)> = g.src.iter().zip(&g.dst).map(|(a, b)| (*a, *b)).collect();
        assert_eq!(set.len(), 14);
        for (a, b) in &set {
            assert!(set.contains(&(*b, *a)));
        }
        assert!(g.dst.windows(2).all(|w| w[0] <= w[1]));
        assert_eq!(g.labels, vec![3, -1]);
    }

    #[test]
    fn cache_round_trips() {
        let d = tempfile::tempdir().unwrap();
        let obj = d.path().join("m-v000.obj");
        let mut b = Vec::new();
        quad().write_obj(&mut b).unwrap();
        std::fs::write(&obj, b).unwrap();
        let a = load_graph(&obj, Some(&d.path().join("cache"))).unwrap();
        assert_eq!(std::fs::read_dir(d.path().join("cache")).unwrap().count(), 1);
        let c = load_graph(&obj, Some(&d.path().join("cache"))).unwrap();
        assert_eq!(a, c);
        assert_eq!(a, load_graph(&obj, None).unwrap());
    }

    #[test]
    fn split_by_base_reproducibly() {
        assert_eq!(base_of("build/remesh/a-v001/a-v001-r0.4.obj"), "a");
        assert_eq!(base_of("x/fighter-jet-v012.obj"), "fighter-jet");
        let paths: Vec<String> =
            ["a", "b", "c"].iter().flat_map(|b| (0..5).map(move |i| format!("d/{b}-v{i:03}.obj"))).collect();
        let s = split(&paths, &["c".into()], 0.4, 1).unwrap();
        assert_eq!(s.train.len(), 10);
        assert_eq!((s.val.len(), s.test.len()), (2, 3));
        assert!(s.val.iter().chain(&s.test).all(|p| base_of(p) == "c"));
        assert_eq!(s, split(&paths, &["c".into()], 0.4, 1).unwrap());
        assert!(split(&paths, &["zz".into()], 0.4, 1).is_err());
        assert_eq!(variant_of("build/remesh/a-v001/a-v001-r0.4.obj"), "a-v001");
        assert_eq!(variant_of("x/fighter-jet-v012.obj"), "fighter-jet-v012");
        // A variant's remeshes stay on one side.
        let mut paths = paths.clone();
        paths.extend((0..5).map(|i| format!("r/c-v{i:03}-r1.0.obj")));
        let s = split(&paths, &["c".into()], 0.4, 3).unwrap();
        assert_eq!((s.val.len(), s.test.len()), (4, 6));
        for v in &s.val {
            assert!(s.test.iter().all(|t| variant_of(t) != variant_of(v)), "{v} on both sides");
        }
    }
}
