//! Managed Python environments and the remesh stage, with the real environment from the
//! package index (pymeshlab). Environments live in a directory shared by the test runs
//! (`HANGAR_ENV_DIR` under target/), so pip runs once per machine, not per test.

mod common;
use common::Ws;
use std::path::{Path, PathBuf};

fn shared_envs() -> PathBuf {
    PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("hangar-test-envs")
}

fn run_with_envs(ws: &Ws, envs: &Path, args: &[&str]) -> common::Run {
    let out = ws.cmd(args).env("HANGAR_ENV_DIR", envs).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let json = serde_json::from_str(stdout.trim()).unwrap_or(serde_json::Value::Null);
    common::Run { code: out.status.code().unwrap_or(-1), stdout, stderr, json }
}

/// The environment directories under `root` (beside them: their `.lock` files).
fn env_dirs(root: &Path) -> Vec<PathBuf> {
    std::fs::read_dir(root).unwrap().flatten().map(|e| e.path()).filter(|p| p.is_dir()).collect()
}

#[test]
fn two_processes_sharing_an_environment_root_create_it_once() {
    // Two runs with their own workspaces and caches but one HANGAR_ENV_DIR (parallel
    // runs, Slurm nodes): the second waits for the first's creation instead of racing it.
    let envs = tempfile::tempdir().unwrap();
    let pipe = "stages:\n  py:\n    env: { python: req.txt }\n    run: python -c 'import sys; print(sys.prefix)' > ${out}\n    outs: [py.txt]\n";
    let (a, b) = (Ws::new(), Ws::new());
    for ws in [&a, &b] {
        ws.write("req.txt", "# no packages: only the venv itself\n");
        ws.write("p.yaml", pipe);
    }
    let spawn = |ws: &Ws| ws.cmd(&["run", "p.yaml"]).env("HANGAR_ENV_DIR", envs.path()).output().unwrap();
    let (ra, rb) = std::thread::scope(|s| {
        let ta = s.spawn(|| spawn(&a));
        let tb = s.spawn(|| spawn(&b));
        (ta.join().unwrap(), tb.join().unwrap())
    });
    for r in [&ra, &rb] {
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    }
    let created = [&ra, &rb]
        .iter()
        .filter(|r| String::from_utf8_lossy(&r.stderr).contains("creating the Python environment"))
        .count();
    assert_eq!(created, 1, "one creation, the other run waited and reused it");
    assert_eq!(a.read("py.txt"), b.read("py.txt"), "both ran in the same environment");
    assert_eq!(env_dirs(envs.path()).len(), 1);
}

#[test]
fn an_environment_is_created_once_for_two_jobs_and_reused() {
    let ws = Ws::new();
    let envs = tempfile::tempdir().unwrap();
    ws.write("req.txt", "six==1.16.0\n");
    ws.write(
        "p.yaml",
        "inputs:\n  v: { values: [a, b] }\nstages:\n  py:\n    foreach: v\n    env: { python: req.txt }\n    \
         run: python -c 'import six, sys; print(six.__version__, sys.prefix)' > ${out}\n    outs: [\"py/${item}.txt\"]\n",
    );
    let r = run_with_envs(&ws, envs.path(), &["run", "p.yaml", "--jobs", "2"]);
    assert_eq!(r.code, 0, "{}\n{}", r.stdout, r.stderr);
    assert_eq!(r.stderr.matches("creating the Python environment").count(), 1, "{}", r.stderr);
    let a = ws.read("py/a.txt");
    assert!(a.starts_with("1.16.0 ") && a.contains(&envs.path().display().to_string()), "{a}");
    assert_eq!(env_dirs(envs.path()).len(), 1, "one environment directory");
    // Reused: nothing is created and nothing runs.
    let r = run_with_envs(&ws, envs.path(), &["run", "p.yaml", "--json"]);
    assert_eq!(r.json["jobs"]["ran"], 0, "{}", r.stdout);
    assert!(!r.stderr.contains("creating"));
    // A half-made environment (no completion marker) is never used: it is made again.
    let dir = env_dirs(envs.path()).remove(0);
    std::fs::remove_file(dir.join(".hangar-env-complete")).unwrap();
    let r = run_with_envs(&ws, envs.path(), &["run", "p.yaml", "--force", "py"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!(r.stderr.matches("creating the Python environment").count(), 1, "{}", r.stderr);
    // Another pin is another environment, and a changed key for the stage.
    ws.write("req.txt", "six==1.17.0\n");
    let r = run_with_envs(&ws, envs.path(), &["run", "p.yaml", "--json"]);
    assert_eq!(r.json["jobs"]["ran"], 2, "{}\n{}", r.stdout, r.stderr);
    assert!(ws.read("py/b.txt").starts_with("1.17.0 "));
}

#[test]
fn a_bad_pin_is_a_clear_error_and_leaves_no_environment() {
    let ws = Ws::new();
    let envs = tempfile::tempdir().unwrap();
    ws.write("req.txt", "six==0.0.0.0.1\n");
    ws.write("p.yaml", "stages:\n  py:\n    env: { python: req.txt }\n    run: python -c 1 > ${out}\n    outs: [o]\n");
    let r = run_with_envs(&ws, envs.path(), &["run", "p.yaml", "--json"]);
    assert_eq!(r.code, 1, "{}", r.stdout);
    let msg = r.json["failures"][0]["message"].as_str().unwrap();
    assert!(msg.contains("pip install -r") && msg.contains("req.txt") && msg.contains("check the pins"), "{msg}");
    assert!(env_dirs(envs.path()).is_empty(), "a failed install is removed");
}

fn remesh_pipeline(ws: &Ws, root: &Path) {
    std::fs::create_dir_all(ws.p("stages")).unwrap();
    for f in ["remesh.py", "requirements-remesh.txt"] {
        std::fs::copy(root.join("stages").join(f), ws.p("stages").join(f)).unwrap();
    }
    ws.write(
        "p.yaml",
        "params:\n  targets: [0.4, 0.6, 0.8, 1.0]\ninputs:\n  meshes: { glob: \"in/*.obj\" }\nstages:\n  remesh:\n    foreach: meshes\n    uses: remesh\n    \
         env: { python: stages/requirements-remesh.txt }\n    with: { mesh: \"${item}\", script: stages/remesh.py, targets: \"${params.targets}\" }\n    \
         outs: [\"out/${item.stem}/\"]\n    timeout: 15m\n",
    );
}

#[test]
fn remeshing_keeps_labels_hits_the_targets_and_caches() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let ws = Ws::new();
    remesh_pipeline(&ws, root);
    ws.write("in/sphere.obj", &common::labelled_sphere(24));
    // And a real labelled mesh from the variants stage.
    let entries = hangar::variants::spec::read(&root.join("examples/specs/aircraft.yaml")).unwrap();
    let ac = root.join("examples/aircraft/turboprop.yaml");
    let e = hangar::variants::spec::for_aircraft(&entries, &ac).unwrap();
    hangar::variants::run(&ac, e, 0, 1, &hangar::geom::build::Tess::density(0.5), &ws.p("in")).unwrap();
    for ext in ["cad.json", "igs", "params.json"] {
        std::fs::remove_file(ws.p(&format!("in/turboprop-v000.{ext}"))).unwrap();
    }
    let envs = shared_envs();
    let r = run_with_envs(&ws, &envs, &["run", "p.yaml", "--json"]);
    assert_eq!(r.code, 0, "{}\n{}", r.stdout, r.stderr);
    assert_eq!(r.json["jobs"]["ran"], 2);
    for t in ["0.4", "0.6", "0.8", "1.0"] {
        for stem in ["sphere", "turboprop-v000"] {
            let q: serde_json::Value =
                serde_json::from_str(&ws.read(&format!("out/{stem}/{stem}-r{t}.quality.json"))).unwrap();
            let rel = q["quality"]["edge_mean_rel"].as_f64().unwrap();
            assert!((0.75..1.35).contains(&rel), "{stem} at {t}%: mean edge {rel} x target");
            assert!(q["quality"]["faces"].as_u64().unwrap() > 100);
        }
        // Label survival on the sphere: the label of the region holding the centroid.
        let m = hangar::mesh::read_obj(&ws.p(&format!("out/sphere/sphere-r{t}.obj"))).unwrap();
        let right = m.groups.iter().position(|g| g == "right").unwrap() as u32;
        let good = m
            .triangles
            .iter()
            .zip(&m.face_group)
            .filter(|(tri, g)| {
                let x: f64 = tri.iter().map(|&k| m.positions[k as usize][0]).sum::<f64>() / 3.0;
                (x > 0.0) == (**g == right)
            })
            .count();
        let share = good as f64 / m.triangles.len() as f64;
        assert!(share >= 0.99, "label survival at {t}%: {share}");
        // Written in the geometry's own order (MeshLab's varies run to run): vertices by
        // position, each face from its lowest vertex. (Read from the text: the OBJ reader
        // renumbers vertices.)
        let text = ws.read(&format!("out/sphere/sphere-r{t}.obj"));
        let nums = |l: &str| l.split_whitespace().skip(1).map(|x| x.parse::<f64>().unwrap()).collect::<Vec<f64>>();
        let v: Vec<Vec<f64>> = text.lines().filter(|l| l.starts_with("v ")).map(nums).collect();
        assert!(v.windows(2).all(|w| w[0] <= w[1]), "vertices not by position at {t}%");
        assert!(text.lines().filter(|l| l.starts_with("f ")).map(nums).all(|f| f[0] < f[1] && f[0] < f[2]));
        let tm = hangar::mesh::read_obj(&ws.p(&format!("out/turboprop-v000/turboprop-v000-r{t}.obj"))).unwrap();
        for part in ["fuselage", "wing", "stabilizer", "engine"] {
            let gi = tm.groups.iter().position(|g| g == part).unwrap() as u32;
            assert!(tm.face_group.contains(&gi), "{part} survives remeshing at {t}%");
        }
    }
    // Second run: the environment and the results are reused.
    let r = run_with_envs(&ws, &envs, &["run", "p.yaml", "--json"]);
    assert_eq!(r.json["jobs"]["ran"], 0);
    assert!(!r.stderr.contains("creating"), "{}", r.stderr);
    // Editing the script re-runs remeshing (its content is in the key).
    ws.write("stages/remesh.py", &(ws.read("stages/remesh.py") + "\n# edited\n"));
    let st = run_with_envs(&ws, &envs, &["status", "p.yaml", "--json"]);
    assert!(st.stdout.contains("input `stages/remesh.py` changed"), "{}", st.stdout);
}

/// Every file under `dir`, by path relative to it, with its bytes.
fn files_under(dir: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    hangar::fingerprint::walk_files(dir)
        .unwrap()
        .into_iter()
        .map(|rel| {
            let bytes = std::fs::read(dir.join(&rel)).unwrap();
            (rel, bytes)
        })
        .collect()
}

#[test]
fn remeshing_gives_the_same_bytes_from_any_workspace_environment_or_slot_count() {
    // A content-hashed cache, local or remote, serves one machine's bytes under another's
    // key: that is only sound if nothing but the inputs reaches the bytes. Two workspaces
    // at different paths (one deep, with spaces), two environments created at different
    // paths, their own caches, one and two cpu slots: the same job keys and the same bytes.
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let base = tempfile::tempdir().unwrap();
    let deep = base.path().join("another lab/with spaces/and depth");
    std::fs::create_dir_all(&deep).unwrap();
    let a = Ws::new();
    let b = Ws { dir: tempfile::Builder::new().prefix("a workspace named otherwise-").tempdir_in(&deep).unwrap() };
    let other_envs = tempfile::Builder::new().prefix("environments-elsewhere-").tempdir().unwrap();
    let entries = hangar::variants::spec::read(&root.join("examples/specs/aircraft.yaml")).unwrap();
    let ac = root.join("examples/aircraft/turboprop.yaml");
    let e = hangar::variants::spec::for_aircraft(&entries, &ac).unwrap();
    let made = tempfile::tempdir().unwrap();
    hangar::variants::run(&ac, e, 0, 1, &hangar::geom::build::Tess::density(0.5), made.path()).unwrap();
    for (ws, envs, jobs) in [(&a, shared_envs(), "1"), (&b, other_envs.path().to_path_buf(), "2")] {
        remesh_pipeline(ws, root);
        ws.write("p.yaml", &ws.read("p.yaml").replace("[0.4, 0.6, 0.8, 1.0]", "[0.8, 1.0]"));
        ws.write("in/turboprop-v000.obj", &std::fs::read_to_string(made.path().join("turboprop-v000.obj")).unwrap());
        ws.write("in/sphere.obj", &common::labelled_sphere(24));
        let r = run_with_envs(ws, &envs, &["run", "p.yaml", "--jobs", jobs, "--json"]);
        assert_eq!((r.code, &r.json["jobs"]["ran"]), (0, &serde_json::json!(2)), "{}\n{}", r.stdout, r.stderr);
    }
    assert_eq!(env_dirs(other_envs.path()).len(), 1, "the second workspace made its own environment");
    let (out_a, out_b) = (files_under(&a.p("out")), files_under(&b.p("out")));
    assert_eq!(out_a.keys().collect::<Vec<_>>(), out_b.keys().collect::<Vec<_>>());
    assert!(out_a.len() >= 8, "{:?}", out_a.keys());
    for (rel, bytes) in &out_a {
        assert!(bytes == &out_b[rel], "{rel} differs between the two workspaces");
    }
    let keys = |ws: &Ws| {
        let lock = hangar_engine::lockfile::Lockfile::read(ws.path());
        let jobs = lock.pipelines.values().flat_map(|p| p.stages.values()).flatten();
        jobs.map(|(id, j)| format!("{id} {}", j.key.as_deref().unwrap_or("-"))).collect::<Vec<_>>()
    };
    let (keys_a, keys_b) = (keys(&a), keys(&b));
    assert_eq!(keys_a.len(), 2, "{}", a.read("hangar.lock"));
    assert_eq!(keys_a, keys_b);
}

/// The same labelled mesh in another order: vertices in reverse, each face turned by one
/// (its orientation kept), the groups and the faces within each in reverse.
fn reordered_obj(obj: &str) -> String {
    let mut verts = Vec::new();
    let mut groups: Vec<(String, Vec<[usize; 3]>)> = Vec::new();
    for line in obj.lines() {
        let mut w = line.split_whitespace();
        match w.next() {
            Some("v") => verts.push(line.to_string()),
            Some("g") => groups.push((line.to_string(), Vec::new())),
            Some("f") => {
                let ix: Vec<usize> = w.map(|t| t.split('/').next().unwrap().parse().unwrap()).collect();
                groups.last_mut().expect("faces after a group").1.push([ix[0], ix[1], ix[2]]);
            }
            _ => {}
        }
    }
    let n = verts.len();
    let mut out: String = verts.iter().rev().map(|v| format!("{v}\n")).collect();
    for (g, faces) in groups.iter().rev() {
        out += &format!("{g}\n");
        for f in faces.iter().rev() {
            let [a, b, c] = f.map(|i| n + 1 - i);
            out += &format!("f {b} {c} {a}\n");
        }
    }
    out
}

#[test]
fn remeshing_depends_on_the_geometry_not_on_the_order_of_its_input() {
    // The remesher's result follows the order of its input, and the boolean union's
    // output order followed its threads: A-10-v002 gave two remeshes in three cold runs.
    // The same mesh written in another order must give the same bytes.
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let ws = Ws::new();
    remesh_pipeline(&ws, root);
    ws.write("p.yaml", &ws.read("p.yaml").replace("[0.4, 0.6, 0.8, 1.0]", "[1.0]"));
    let entries = hangar::variants::spec::read(&root.join("examples/specs/aircraft.yaml")).unwrap();
    let ac = root.join("examples/aircraft/turboprop.yaml");
    let e = hangar::variants::spec::for_aircraft(&entries, &ac).unwrap();
    let made = tempfile::tempdir().unwrap();
    hangar::variants::run(&ac, e, 0, 1, &hangar::geom::build::Tess::density(0.5), made.path()).unwrap();
    let obj = std::fs::read_to_string(made.path().join("turboprop-v000.obj")).unwrap();
    let reordered = reordered_obj(&obj);
    assert_ne!(obj, reordered);
    ws.write("in/a.obj", &obj);
    ws.write("in/b.obj", &reordered);
    let r = run_with_envs(&ws, &shared_envs(), &["run", "p.yaml", "--jobs", "2", "--json"]);
    assert_eq!((r.code, &r.json["jobs"]["ran"]), (0, &serde_json::json!(2)), "{}\n{}", r.stdout, r.stderr);
    let (a, b) = (ws.read("out/a/a-r1.0.obj"), ws.read("out/b/b-r1.0.obj"));
    assert!(a.lines().filter(|l| l.starts_with("f ")).count() > 1000);
    assert!(a == b, "the reordered input gave another remesh");
}

/// Unites one part's cubes with `stages/remesh.py`'s `unite`, with shells whose boxes are
/// apart put side by side (as the script does) and with the boolean for every pair, and
/// prints per case: booleans called each way, faces, and whether the two meshes are equal.
const UNION_CHECK: &str = r#"
import sys
import numpy as np, pymeshlab as ml
sys.path.insert(0, "stages")
import remesh

def cube(c, s):
    v = [[c[0] + s * x, c[1] + s * y, c[2] + s * z] for x in (0, 1) for y in (0, 1) for z in (0, 1)]
    f = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    return v, f

cases = {
    "apart": [cube((0, 0, 0), 1), cube((3, 0.2, 0.1), 1)],
    "overlapping": [cube((0, 0, 0), 1), cube((0.5, 0.4, 0.3), 1)],
    "chain": [cube((0, 0, 0), 1), cube((3, 0, 0), 1), cube((3.5, 0.4, 0.3), 1)],
}
calls = [0]
boolean = ml.MeshSet.generate_boolean_union
def counted(self, *a, **k):
    calls[0] += 1
    return boolean(self, *a, **k)
ml.MeshSet.generate_boolean_union = counted
shortcut = remesh.apart
for name, cubes in cases.items():
    verts, faces = [], []
    for v, f in cubes:
        faces += [[len(verts) + i for i in t] for t in f]
        verts += v
    results = []
    for rule in (shortcut, lambda *a: False):
        remesh.apart = rule
        calls[0] = 0
        ms = ml.MeshSet()
        base, parts, joined = remesh.unite(ms, ml, np, verts, faces, [0] * len(faces), ["wing"], [])
        m = ms.mesh(remesh.canonical(ms, ml, np, base))
        results.append((calls[0], m.vertex_matrix().copy(), m.face_matrix().copy(), joined))
    (c0, v0, f0, j0), (c1, v1, f1, j1) = results
    same = v0.shape == v1.shape and f0.shape == f1.shape and (v0 == v1).all() and (f0 == f1).all() and j0 == j1
    print(name, c0, c1, len(f0), "same" if same else "different")
"#;

#[test]
fn shells_apart_are_united_as_the_boolean_unites_them() {
    // A part's closed shells whose bounding boxes are apart are put side by side without
    // the boolean (which took a third of a remesh job on the default pipeline's aircraft):
    // the result must be the boolean's, bit for bit, and shells that meet must still be
    // united by it.
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let ws = Ws::new();
    remesh_pipeline(&ws, root);
    ws.write("union_check.py", UNION_CHECK);
    ws.write(
        "p.yaml",
        "stages:\n  check:\n    env: { python: stages/requirements-remesh.txt }\n    \
         run: python union_check.py stages/remesh.py > ${out}\n    outs: [check.txt]\n",
    );
    let r = run_with_envs(&ws, &shared_envs(), &["run", "p.yaml", "--json"]);
    assert_eq!(r.code, 0, "{}\n{}", r.stdout, r.stderr);
    let lines: Vec<Vec<String>> =
        ws.read("check.txt").lines().map(|l| l.split_whitespace().map(String::from).collect()).collect();
    let case = |name: &str| lines.iter().find(|l| l[0] == name).unwrap_or_else(|| panic!("no {name} in {lines:?}"));
    // Apart: no boolean, the two cubes' 24 faces, the boolean's mesh.
    assert_eq!(case("apart")[1..], ["0", "1", "24", "same"], "{lines:?}");
    // Overlapping: the boolean either way, which cuts each cube where the other enters it
    // (more faces than the two cubes' 24).
    let o = case("overlapping");
    assert_eq!(o[1..3], ["1", "1"], "{lines:?}");
    assert!(o[3].parse::<usize>().unwrap() > 24 && o[4] == "same", "{lines:?}");
    // A chain: the first two apart, the third meeting the second: one boolean, not two.
    assert_eq!(case("chain")[1..3], ["1", "2"], "{lines:?}");
    assert_eq!(case("chain")[4], "same", "{lines:?}");
}

#[test]
fn remesh_failures_are_explained() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let ws = Ws::new();
    remesh_pipeline(&ws, root);
    ws.write("in/empty.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n");
    let envs = shared_envs();
    let r = run_with_envs(&ws, &envs, &["run", "p.yaml", "--json"]);
    assert_eq!(r.code, 1);
    assert!(r.json["failures"][0]["message"].as_str().unwrap().contains("has no faces"), "{}", r.stdout);
    // A job past its timeout is killed.
    std::fs::remove_file(ws.p("in/empty.obj")).unwrap();
    ws.write("in/sphere.obj", &common::labelled_sphere(40));
    ws.write("p.yaml", &ws.read("p.yaml").replace("timeout: 15m", "timeout: 0.3s"));
    let r = run_with_envs(&ws, &envs, &["run", "p.yaml", "--json"]);
    assert_eq!(r.code, 1, "{}", r.stdout);
    let msg = r.json["failures"][0]["message"].as_str().unwrap();
    assert!(msg.contains("timeout") || msg.contains("timed out"), "{msg}");
}
