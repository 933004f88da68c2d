//! pipelines/autosurf-cpu.yaml end to end at a tiny scale, through the real binary: the same
//! file with only its sizes changed (two bases of the reference data, one of them held out,
//! one variant each, one coarse remesh target, one epoch, seeds 1 and 2), then its `tables`
//! stage checked against the run's own evaluation files: the five models with two seeds
//! each, every mean and standard deviation recomputed from the per-seed files, the Table 2
//! counts equal to theirs, both tables in tables.md; then the report (tables as HTML, one
//! training plot per model, renders of one seed per model).

mod common;
use common::{Run, Ws};
use serde_json::Value;
use serde_yaml::Value as Yaml;
use std::path::{Path, PathBuf};

const MODELS: [&str; 5] = ["pointnet2", "pointmlp", "gcn", "gat", "gat-noaug"];
const SEEDS: [u64; 2] = [1, 2];
const PIPELINE: &str = "pipelines/autosurf-cpu.yaml";

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// One pymeshlab environment for every test (as in tests/remesh.rs).
fn envs() -> PathBuf {
    PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("hangar-test-envs")
}

fn hangar(ws: &Ws, args: &[&str]) -> Run {
    let out = ws.cmd(args).env("HANGAR_ENV_DIR", envs()).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let json = serde_json::from_str(stdout.trim()).unwrap_or(Value::Null);
    let r = Run { code: out.status.code().unwrap_or(-1), stdout, stderr, json };
    assert_eq!(r.code, 0, "hangar {args:?} failed:\n{}\n{}", r.stdout, r.stderr);
    r
}

fn json(ws: &Ws, rel: &str) -> Value {
    serde_json::from_str(&ws.read(rel)).unwrap_or_else(|e| panic!("{rel} is not JSON: {e}"))
}

/// `root[path...] = value`, asserting that the key is already there (the pipeline still
/// has the shape this test expects).
fn set(root: &mut Yaml, path: &[&str], value: Yaml) {
    let mut cur = root;
    for k in path {
        cur = cur.get_mut(*k).unwrap_or_else(|| panic!("{PIPELINE} no longer has `{}`", path.join(".")));
    }
    *cur = value;
}

fn yaml(text: &str) -> Yaml {
    serde_yaml::from_str(text).unwrap()
}

/// Mean and sample standard deviation (n - 1), computed here independently of the stage.
fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 { v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    (mean, var.sqrt())
}

fn assert_close(what: &str, got: &Value, want: f64) {
    let g = got.as_f64().unwrap_or_else(|| panic!("{what}: {got} is not a number"));
    assert!((g - want).abs() <= 1e-9 * want.abs().max(1.0), "{what}: tables.json has {g}, the evaluations give {want}");
}

fn symlink(from: &Path, to: &Path) {
    std::fs::create_dir_all(to.parent().unwrap()).unwrap();
    std::os::unix::fs::symlink(from, to).unwrap_or_else(|e| panic!("{} -> {}: {e}", to.display(), from.display()));
}

#[test]
fn the_cpu_pipelines_tables_are_recomputed_from_its_evaluations() {
    let data = repo().join("../shared/data/autosurf-base");
    if !data.is_dir() {
        eprintln!("note: ../shared/data/autosurf-base is missing; skipped (.ci/run requires it)");
        return;
    }
    let ws = tiny_workspace(&data.canonicalize().unwrap());

    let run = hangar(&ws, &["run", PIPELINE, "--json", "--jobs", "2"]);
    let trainings = (MODELS.len() * SEEDS.len()) as u64;
    assert_eq!(run.stage("train", "ran"), trainings, "5 models x 2 seeds: {}", run.stdout);
    assert_eq!(run.stage("evaluate", "ran"), trainings);
    assert_eq!(run.stage("tables", "ran"), 1);

    let tables = json(&ws, "build/autosurf-cpu/tables/tables.json");
    let t1 = tables["table1"].as_array().unwrap();
    let models: Vec<&str> = t1.iter().map(|r| r["model"].as_str().unwrap()).collect();
    assert_eq!(models, MODELS, "every model, in the paper's order");
    for (row, model) in t1.iter().zip(MODELS) {
        let evals = check_table1_row(&ws, row, model);
        check_table2_rows(&tables, "table2", model, &evals, |e| &e["surfaces"]);
        check_table2_rows(&tables, "table2_parts", model, &evals, |e| &e["surfaces"]["parts"]);
        check_sets(&ws, row, model, &evals);
        check_votes_and_parts(&ws, model, &evals);
    }
    check_ablation_and_markdown(&ws);
    check_report(&ws);

    assert_eq!(hangar(&ws, &["run", PIPELINE, "--json", "--jobs", "2"]).ran(), 0, "a re-run does nothing");

    // Deterministic: a second cold run (a fresh cache) writes byte-identical tables.
    let tables = |ws: &Ws| ["tables.json", "tables.md"].map(|f| ws.read(&format!("build/autosurf-cpu/tables/{f}")));
    let first = tables(&ws);
    let fresh = ws.p("cache-again");
    let again = hangar(&ws, &["run", PIPELINE, "--json", "--jobs", "2", "--cache-dir", fresh.to_str().unwrap()]);
    assert_eq!(again.stage("train", "ran"), trainings, "a cold cache trains again: {}", again.stdout);
    assert_eq!(tables(&ws), first, "two cold runs give different tables");
}

/// A workspace with two small bases of `data` (fl42 held out) and the spec, by link, the
/// repo's stages and examples, and [`PIPELINE`] at its tiny size.
fn tiny_workspace(data: &Path) -> Ws {
    let ws = Ws::new();
    for f in ["f02.vsp3", "fl42.vsp3", "Data_Breakdown.json"] {
        symlink(&data.join(f), &ws.p(&format!("data/{f}")));
    }
    for d in ["stages", "examples"] {
        symlink(&repo().join(d), &ws.p(d));
    }
    ws.write(PIPELINE, &tiny_pipeline());
    ws
}

/// [`PIPELINE`] with only its sizes changed: the linked data, one variant each, one coarse
/// remesh target, two epochs, fl42 held out, seeds 1 and 2 on every stage with a seed axis.
fn tiny_pipeline() -> String {
    let mut p: Yaml = serde_yaml::from_str(&std::fs::read_to_string(repo().join(PIPELINE)).unwrap()).unwrap();
    set(&mut p, &["params", "data"], yaml("data"));
    set(&mut p, &["params", "variants"], yaml("1"));
    set(&mut p, &["params", "remesh_targets_pct"], yaml("[2.0]"));
    // Two epochs: the augmentation schedule is 0 at the first, so the second tells the
    // model from its ablation (and the determinism check below covers augmented steps).
    set(&mut p, &["params", "train", "epochs"], yaml("2"));
    set(&mut p, &["params", "holdout"], yaml("[fl42]"));
    let mut with_seeds = vec![];
    for (name, stage) in p["stages"].as_mapping_mut().unwrap() {
        if let Some(axis) = stage.get_mut("matrix").and_then(|m| m.get_mut("seed")) {
            *axis = yaml("[1, 2]");
            with_seeds.push(name.as_str().unwrap().to_string());
        }
    }
    for s in ["train", "predict_calibration", "predict_test", "calibrate", "cadmap", "evaluate"] {
        assert!(with_seeds.iter().any(|n| n == s), "{PIPELINE}: stage `{s}` has no seed axis ({with_seeds:?})");
    }
    serde_yaml::to_string(&p).unwrap()
}

/// `model`'s Table 1 row against its per-seed evaluation files (held-out test meshes):
/// the seeds, the accuracy and coverage means and deviations, each seed's accuracy, the
/// target coverage. Returns the evaluations, in seed order.
fn check_table1_row(ws: &Ws, row: &Value, model: &str) -> Vec<Value> {
    assert_eq!(row["seeds"], serde_json::json!(SEEDS), "{model}");
    let evals: Vec<Value> = SEEDS
        .iter()
        .map(|s| {
            let e = json(ws, &format!("build/autosurf-cpu/evaluation-{model}-s{s}/evaluation.json"));
            assert_eq!((e["model"].as_str(), e["seed"].as_u64()), (Some(model), Some(*s)));
            let meshes = e["test_meshes"].as_array().unwrap();
            assert!(!meshes.is_empty(), "{model} seed {s}: no test meshes");
            assert!(meshes.iter().all(|m| m.as_str().unwrap().starts_with("fl42-")), "held out: {meshes:?}");
            e
        })
        .collect();
    let acc: Vec<f64> = evals.iter().map(|e| e["faces"]["accuracy"].as_f64().unwrap()).collect();
    let (mean, std) = mean_std(&acc);
    assert_close(&format!("{model} mean"), &row["mean"], mean);
    assert_close(&format!("{model} std"), &row["std"], std);
    for (p, a) in row["per_seed"].as_array().unwrap().iter().zip(&acc) {
        assert_close(&format!("{model} seed {}", p["seed"]), &p["face_accuracy"], *a);
    }
    let cov: Vec<f64> = evals.iter().map(|e| e["faces"]["conformal"]["coverage"].as_f64().unwrap()).collect();
    let (cmean, cstd) = mean_std(&cov);
    assert_close(&format!("{model} coverage mean"), &row["coverage"]["mean"], cmean);
    assert_close(&format!("{model} coverage std"), &row["coverage"]["std"], cstd);
    assert_close(&format!("{model} target"), &row["target_coverage"], 0.95);
    evals
}

/// Table 2 (`table`: per surface or per part): `model`'s top-1 row, then its conformal rows
/// by the paper's and the strict vote, each seed's counts those of its file in `evals`
/// (under `counts_of`), the best-trained seed's counts beside the means.
fn check_table2_rows(tables: &Value, table: &str, model: &str, evals: &[Value], counts_of: fn(&Value) -> &Value) {
    let rows: Vec<&Value> = tables[table].as_array().unwrap().iter().filter(|r| r["model"] == model).collect();
    let votings: Vec<&str> = rows.iter().map(|r| r["voting"].as_str().unwrap()).collect();
    assert_eq!(votings, ["top1", "conformal", "conformal_strict"], "{table} {model}");
    for (r, key) in rows.iter().zip(["without_conformal", "with_conformal", "with_conformal_strict"]) {
        check_table2_row(r, model, key, evals, counts_of);
        // The best-trained seed: the highest best validation accuracy of its training.
        let val = |s: &Value| s["training"]["best_val_acc"].as_f64().unwrap();
        let t1 = tables["table1"].as_array().unwrap().iter().find(|t| t["model"] == model).unwrap();
        let seeds = t1["per_seed"].as_array().unwrap();
        let best = seeds.iter().fold(&seeds[0], |b, s| if val(s) > val(b) { s } else { b });
        assert_eq!(r["best"]["seed"], best["seed"], "{table} {model} {key}: the best-trained seed");
        let per = r["per_seed"].as_array().unwrap().iter().find(|p| p["seed"] == best["seed"]).unwrap();
        assert_eq!(&r["best"], per, "{table} {model} {key}");
    }
}

/// One Table 2 row against the evaluations' `<counts_of>.<key>` counts: per seed, then the
/// means and deviations, the accuracy and the most under-refined units of any seed.
fn check_table2_row(r: &Value, model: &str, key: &str, evals: &[Value], counts_of: fn(&Value) -> &Value) {
    const COUNTS: [&str; 3] = ["incorrect", "under_refined", "over_refined"];
    let (mut per, mut acc) = ([vec![], vec![], vec![]], vec![]);
    for (p, e) in r["per_seed"].as_array().unwrap().iter().zip(evals) {
        let c = &counts_of(e)[key];
        let n = |k: &str| c[k].as_u64().unwrap();
        let want =
            [n("under_refined") + n("over_refined") + n("wrong_same_level"), n("under_refined"), n("over_refined")];
        for (i, k) in COUNTS.into_iter().enumerate() {
            assert_eq!(p[k].as_u64(), Some(want[i]), "{model} {key} seed {}: {k}", p["seed"]);
            per[i].push(want[i] as f64);
        }
        acc.push(n("correct") as f64 / (n("surfaces") - n("unlabelled")) as f64);
    }
    for (i, k) in COUNTS.into_iter().enumerate() {
        let (m, s) = mean_std(&per[i]);
        assert_close(&format!("{model} {key} {k} mean"), &r[k]["mean"], m);
        assert_close(&format!("{model} {key} {k} std"), &r[k]["std"], s);
    }
    let (m, s) = mean_std(&acc);
    assert_close(&format!("{model} {key} accuracy mean"), &r["accuracy"]["mean"], m);
    assert_close(&format!("{model} {key} accuracy std"), &r["accuracy"]["std"], s);
    let most = per[1].iter().cloned().fold(0.0, f64::max);
    assert_eq!(r["max_under_refined"].as_f64(), Some(most), "{model} {key}");
}

/// The ablation is what its name says (gat augments, gat-noaug does not), and tables.md
/// holds both tables.
fn check_ablation_and_markdown(ws: &Ws) {
    for s in SEEDS {
        let aug =
            |m: &str| json(ws, &format!("build/autosurf-cpu/model-{m}-s{s}/config.json"))["train"]["augment"].clone();
        assert!(aug("gat").is_object() && aug("gat-noaug").is_null(), "seed {s}: gat augments, gat-noaug does not");
    }
    let md = ws.read("build/autosurf-cpu/tables/tables.md");
    for want in [
        "## Table 1: held-out face accuracy",
        "| model | held-out face accuracy % |",
        "## Table 2: misclassified aircraft parts on the held-out data",
        "## Table 2 per CAD surface",
        "| model | incorrect | under-refined | over-refined | accuracy % |",
        "| the model without augmentation + conformal |",
        "| naive GCN + conformal (strict vote) |",
        "## Prediction sets on the test faces",
    ] {
        assert!(md.contains(want), "tables.md has no `{want}`:\n{md}");
    }
}

/// Table 1's prediction-set figures: each the mean over seeds of what the seed's sets,
/// rebuilt here from its calibration and test predictions, give.
fn check_sets(ws: &Ws, row: &Value, model: &str, evals: &[Value]) {
    let (mut sizes, mut singletons) = (vec![], vec![]);
    for s in SEEDS {
        let rel = format!("build/autosurf-cpu/calibration-{model}-s{s}-aps_randomized/calibration.json");
        let cal: hangar::conformal::Calibration = serde_json::from_value(json(ws, &rel)).unwrap();
        let dir = ws.p(&format!("build/autosurf-cpu/predict-{model}-s{s}/test"));
        let (mut probs, mut n) = (vec![], 0usize);
        let mut files: Vec<PathBuf> = std::fs::read_dir(&dir).unwrap().flatten().map(|e| e.path()).collect();
        files.sort();
        for path in files {
            let name = path.file_name().unwrap().to_string_lossy().into_owned();
            let Some(stem) = name.strip_suffix(".probs.csv") else { continue };
            let rows = hangar::conformal::read_probs_csv(&path).unwrap();
            let labels = std::fs::read_to_string(dir.join(format!("{stem}.labels.csv"))).unwrap();
            let labels: Vec<i64> =
                labels.lines().filter(|l| !l.trim().is_empty()).map(|l| l.trim().parse().unwrap()).collect();
            probs.extend(rows.into_iter().zip(labels).filter(|(_, l)| *l >= 0).map(|(r, _)| r));
            n += 1;
        }
        assert!(n > 0, "{model} seed {s}: no test predictions");
        // Rows in stem order, as the evaluation reads them (randomised sets draw by row).
        let sets = hangar::conformal::prediction_sets(&cal, &probs).unwrap();
        let size = |set: &Vec<bool>| set.iter().filter(|&&b| b).count();
        sizes.push(sets.iter().map(size).sum::<usize>() as f64 / sets.len() as f64);
        singletons.push(sets.iter().filter(|s| size(s) == 1).count() as f64 / sets.len() as f64);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    assert_close(&format!("{model} mean set size"), &row["sets"]["mean_set_size"]["mean"], mean(&sizes));
    assert_close(&format!("{model} singleton share"), &row["sets"]["singleton_share"]["mean"], mean(&singletons));
    let low: Vec<f64> =
        evals.iter().map(|e| e["faces"]["conformal"]["per_mesh_coverage"]["min"].as_f64().unwrap()).collect();
    assert_close(&format!("{model} lowest mesh coverage"), &row["sets"]["min_mesh_coverage"]["mean"], mean(&low));
    assert_eq!(row["sets"]["method"], "aps_randomized", "{model}: the pipeline's set construction");
    let compared: Vec<&str> =
        row["sets_compared"].as_array().unwrap().iter().map(|f| f["method"].as_str().unwrap()).collect();
    assert_eq!(compared, ["aps", "raps"], "{model}: the constructions measured beside it");
}

/// The paper's vote rule (a single majority class, else the more refined of the two most
/// voted; equal votes to the lower class index, equal ranks to the more voted), written
/// again here from its wording.
fn paper_vote(votes: &[u64], faces: u64, rank: &[u64]) -> Option<usize> {
    if faces == 0 {
        return None;
    }
    let majorities: Vec<usize> = (0..votes.len()).filter(|&c| 2 * votes[c] > faces).collect();
    if let [only] = majorities.as_slice() {
        return Some(*only);
    }
    let mut by_votes: Vec<usize> = (0..votes.len()).collect();
    by_votes.sort_by_key(|&c| (std::cmp::Reverse(votes[c]), c));
    let (a, b) = (by_votes[0], by_votes[1]);
    if votes[a] == 0 {
        // No votes at all: the most refined class, lower index on equal ranks.
        return (0..rank.len()).rev().max_by_key(|&c| rank[c]);
    }
    Some(if votes[b] > 0 && rank[b] > rank[a] { b } else { a })
}

/// Every test mesh's conformal votes follow the paper's rule (`conformal`) and never pick
/// a coarser class than it under the strict rule; the evaluation counts every part of the
/// test meshes' CAD models (counted or left out).
fn check_votes_and_parts(ws: &Ws, model: &str, evals: &[Value]) {
    let names = ["fuselage", "stabilizer", "engine", "wing"];
    for (s, e) in SEEDS.iter().zip(evals) {
        let mut parts = 0u64;
        for stem in e["test_meshes"].as_array().unwrap() {
            let f =
                json(ws, &format!("build/autosurf-cpu/cadmap-{model}-s{s}/{}.surfaces.json", stem.as_str().unwrap()));
            let rank: Vec<u64> = f["refinement_rank"].as_array().unwrap().iter().map(|r| r.as_u64().unwrap()).collect();
            let mut seen = std::collections::BTreeSet::new();
            for surf in f["surfaces"].as_array().unwrap() {
                seen.insert((
                    surf["geom"].as_str().unwrap().to_string(),
                    surf["true_part"].as_str().unwrap().to_string(),
                ));
                let (c, strict) = (&surf["conformal"], &surf["conformal_strict"]);
                let votes: Vec<u64> = c["votes"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
                let want = paper_vote(&votes, c["faces"].as_u64().unwrap(), &rank).map(|l| names[l]);
                assert_eq!(c["label"].as_str(), want, "{model} seed {s} {stem} {}: the paper's rule", surf["id"]);
                let idx = |v: &Value| v["label"].as_str().and_then(|l| names.iter().position(|n| *n == l));
                if let (Some(p), Some(q)) = (idx(c), idx(strict)) {
                    assert!(rank[q] >= rank[p], "{model} seed {s} {stem}: the strict vote is never coarser");
                }
            }
            parts += seen.iter().filter(|(_, p)| names.contains(&p.as_str())).count() as u64;
        }
        let p = &e["surfaces"]["parts"];
        assert_eq!(
            p["evaluated"].as_u64().unwrap() + p["left_out"].as_u64().unwrap(),
            parts,
            "{model} seed {s}: parts"
        );
        assert!(p["evaluated"].as_u64().unwrap() > 0);
    }
}

/// The report: the tables as HTML, one training plot per model, renders of one seed each.
fn check_report(ws: &Ws) {
    let rep = hangar(ws, &["report", PIPELINE, "--json"]);
    assert_eq!(rep.json["notes"], serde_json::json!([]), "every section drawn: {}", rep.stdout);
    let page = ws.read("report/index.html");
    for id in [
        "table1-tables",
        "table2-tables",
        "training-train[model=gat]",
        "training-train[model=gcn]",
        "training-train[model=pointnet2]",
        "training-train[model=pointmlp]",
    ] {
        assert!(page.contains(&format!("<table id=\"{id}\">")), "no table `{id}` in the report");
    }
    assert!(!page.contains("id=\"training-train[model=gat,seed=1]\""), "seeds of a model share one plot");
    let images = rep.json["images"].as_u64().unwrap();
    assert!((1..=40).contains(&images), "5 models x 2 meshes x 2 views, twice at most: {images}");
}
