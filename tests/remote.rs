//! The shared remote cache, through the real binary, against a `file://` folder always and
//! against a real S3 server (Garage, started by `.ci/garage-up.sh`) when HANGAR_TEST_S3 is
//! set: a fresh workspace pulls instead of running, an edit runs only its branch and
//! pushes it, a damaged remote object is caught and recomputed, two writers of one key
//! leave one valid entry, a remote that dies mid-run or refuses the credentials costs a
//! warning and never a wrong result.

mod common;

use common::{copy_tree, Run, Ws};
use object_store::ObjectStoreExt;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;

static PREFIX: AtomicUsize = AtomicUsize::new(0);

/// One remote under test.
enum Backend {
    File(tempfile::TempDir),
    S3 { prefix: String, endpoint: String },
}

impl Backend {
    fn url(&self) -> String {
        match self {
            Backend::File(d) => format!("file://{}", d.path().display()),
            Backend::S3 { prefix, .. } => format!("s3://{}/{prefix}", var("HANGAR_TEST_S3_BUCKET")),
        }
    }

    fn name(&self) -> &'static str {
        match self {
            Backend::File(_) => "file",
            Backend::S3 { .. } => "s3",
        }
    }

    /// This backend with its S3 traffic sent to `endpoint` instead (a proxy, a dead port).
    fn via(&self, endpoint: &str) -> Backend {
        match self {
            Backend::S3 { prefix, .. } => Backend::S3 { prefix: prefix.clone(), endpoint: endpoint.into() },
            Backend::File(_) => unreachable!("file remotes have no endpoint"),
        }
    }

    /// `hangar ARGS --remote URL --remote-mode MODE` in `ws`, with this backend's
    /// credentials (and none of the caller's).
    fn cmd(&self, ws: &Ws, args: &[&str], mode: &str) -> Command {
        let mut c = self.bare(ws, args);
        c.args(["--remote", &self.url(), "--remote-mode", mode]);
        c
    }

    /// `hangar ARGS` with this backend's credentials in the environment only.
    fn bare(&self, ws: &Ws, args: &[&str]) -> Command {
        let mut c = ws.cmd(args);
        for v in ["AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY", "AWS_ENDPOINT_URL", "AWS_ENDPOINT", "AWS_PROFILE"] {
            c.env_remove(v);
        }
        c.env("HOME", ws.path()).env_remove("HANGAR_REMOTE").env_remove("HANGAR_REMOTE_MODE");
        if let Backend::S3 { endpoint, .. } = self {
            c.env("AWS_ACCESS_KEY_ID", var("HANGAR_TEST_S3_KEY_ID"))
                .env("AWS_SECRET_ACCESS_KEY", var("HANGAR_TEST_S3_SECRET"))
                .env("AWS_REGION", var("HANGAR_TEST_S3_REGION"))
                .env("AWS_ENDPOINT_URL", endpoint);
        }
        c
    }

    fn run(&self, ws: &Ws, pipeline: &str, mode: &str, extra: &[&str]) -> Run {
        let mut args = vec!["run", pipeline, "--json"];
        args.extend_from_slice(extra);
        let r = output(self.cmd(ws, &args, mode));
        assert_eq!(r.code, 0, "[{}] hangar run failed:\n{}\n{}", self.name(), r.stdout, r.stderr);
        r
    }

    /// Overwrites the remote object `hash` with `bytes` (a damaged copy).
    fn put_object(&self, hash: &str, bytes: Vec<u8>) {
        let rel = format!("v1/objects/{}/{}", &hash[..2], &hash[2..]);
        match self {
            Backend::File(d) => {
                let p = d.path().join(rel);
                let _ = std::fs::remove_file(&p);
                std::fs::write(p, bytes).unwrap();
            }
            Backend::S3 { prefix, endpoint } => {
                let store = object_store::aws::AmazonS3Builder::new()
                    .with_bucket_name(var("HANGAR_TEST_S3_BUCKET"))
                    .with_access_key_id(var("HANGAR_TEST_S3_KEY_ID"))
                    .with_secret_access_key(var("HANGAR_TEST_S3_SECRET"))
                    .with_region(var("HANGAR_TEST_S3_REGION"))
                    .with_endpoint(endpoint)
                    .with_allow_http(true)
                    .build()
                    .unwrap();
                let path = object_store::path::Path::from(format!("{prefix}/{rel}"));
                let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
                rt.block_on(store.put(&path, bytes.into())).unwrap();
            }
        }
    }
}

fn var(name: &str) -> String {
    std::env::var(name).unwrap_or_else(|_| panic!("{name} is not set (.ci/garage-up.sh prints it)"))
}

fn output(mut c: Command) -> Run {
    let out = c.output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let json = serde_json::from_str(stdout.trim()).unwrap_or(serde_json::Value::Null);
    Run { code: out.status.code().unwrap_or(-1), stdout, stderr, json }
}

/// A fresh `file://` remote, and a fresh prefix on the S3 server when there is one.
fn backends() -> Vec<Backend> {
    let mut v = vec![Backend::File(tempfile::tempdir().unwrap())];
    if std::env::var_os("HANGAR_TEST_S3").is_some() {
        let n = PREFIX.fetch_add(1, Ordering::Relaxed);
        let prefix = format!("t{}-{}-{n}", std::process::id(), hangar::exec::scheduler::now_ms());
        v.push(Backend::S3 { prefix, endpoint: var("HANGAR_TEST_S3_ENDPOINT") });
    } else {
        eprintln!("note: HANGAR_TEST_S3 is not set; the S3 half of this test is skipped (.ci/run sets it)");
    }
    v
}

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The bundled examples and the default pipeline at test size (one variant per aircraft).
fn default_workspace() -> Ws {
    let ws = Ws::new();
    for d in ["examples/aircraft", "examples/specs", "examples/rules"] {
        copy_tree(&repo().join(d), &ws.p(d));
    }
    let src = std::fs::read_to_string(repo().join("pipelines/default.yaml")).unwrap();
    let small = src.replace("  variants: 2\n", "  variants: 1\n").replace("  density: 1.0\n", "  density: 0.5\n");
    assert_ne!(src, small, "pipelines/default.yaml no longer has `variants: 2` and `density: 1.0`");
    ws.write("pipelines/default.yaml", &small);
    ws
}

/// Every file under `build/`, path -> bytes.
fn build_files(ws: &Ws) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(dir: &Path, root: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(&p, root, out);
            } else {
                out.insert(p.strip_prefix(root).unwrap().to_path_buf(), std::fs::read(&p).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(&ws.p("build"), ws.path(), &mut out);
    out
}

fn count(r: &Run, what: &str) -> u64 {
    r.json["jobs"][what].as_u64().unwrap_or(0)
}

const FIRST_STAGES: [&str; 3] = ["--only", "variants", "mesh_settings"];

#[test]
fn a_fresh_workspace_pulls_the_default_pipelines_first_stages_and_an_edit_runs_only_its_branch() {
    for b in backends() {
        let a = default_workspace();
        let cold = b.run(&a, "pipelines/default.yaml", "write", &FIRST_STAGES);
        let total = count(&cold, "total");
        assert!(total >= 8 && count(&cold, "ran") == total, "[{}] {}", b.name(), cold.stdout);
        assert_eq!(cold.json["remote"]["pushed_jobs"].as_u64(), Some(total), "[{}] {}", b.name(), cold.stdout);

        // A fresh clone: the sources only, an empty cache.
        let fresh = default_workspace();
        let pulled = b.run(&fresh, "pipelines/default.yaml", "read", &FIRST_STAGES);
        assert_eq!((count(&pulled, "ran"), count(&pulled, "pulled")), (0, total), "[{}] {}", b.name(), pulled.stdout);
        // Jobs with identical outputs (the same IGES in two variants) pull side by side.
        assert_eq!(pulled.json["remote"]["lookups_failed"].as_u64(), Some(0), "[{}] {}", b.name(), pulled.stdout);
        assert_eq!(build_files(&fresh), build_files(&a), "[{}] pulled outputs differ from the writer's", b.name());
        let again = b.run(&fresh, "pipelines/default.yaml", "read", &FIRST_STAGES);
        assert_eq!((count(&again, "cached"), count(&again, "pulled")), (total, 0), "[{}]", b.name());

        // An edit in the fresh workspace runs its branch only, and pushes it.
        let canard = fresh.read("examples/aircraft/canard.yaml");
        let edited = canard.replacen("Length: 14 }", "Length: 14.5 }", 1);
        assert_ne!(canard, edited, "examples/aircraft/canard.yaml no longer has `Length: 14 }}`");
        fresh.write("examples/aircraft/canard.yaml", &edited);
        let branch = b.run(&fresh, "pipelines/default.yaml", "write", &FIRST_STAGES);
        let canard_settings = cold.json["stages"]["mesh_settings"]["total"].as_u64().unwrap() / 4;
        assert_eq!(branch.json["stages"]["variants"]["ran"].as_u64(), Some(1), "[{}] {}", b.name(), branch.stdout);
        assert_eq!(
            branch.json["stages"]["mesh_settings"]["ran"].as_u64(),
            Some(canard_settings),
            "[{}] {}",
            b.name(),
            branch.stdout
        );
        assert_eq!(count(&branch, "ran"), 1 + canard_settings);
        assert_eq!(branch.json["remote"]["pushed_jobs"].as_u64(), Some(1 + canard_settings), "[{}]", b.name());

        // ...so a third workspace with the same edit runs nothing.
        let third = default_workspace();
        third.write("examples/aircraft/canard.yaml", &edited);
        let r = b.run(&third, "pipelines/default.yaml", "read", &FIRST_STAGES);
        assert_eq!((count(&r, "ran"), count(&r, "pulled")), (0, total), "[{}] {}", b.name(), r.stdout);
        assert_eq!(build_files(&third), build_files(&fresh), "[{}]", b.name());
    }
}

/// A pipeline of `n` small jobs and an aggregate; the jobs write what `cmd` prints.
fn small_pipeline(ws: &Ws, n: usize, cmd: &str) {
    for i in 0..n {
        ws.write(&format!("in/{i:03}.txt"), &format!("item {i}\n"));
    }
    ws.write(
        "p.yaml",
        &format!(
            "inputs:\n  items: {{ glob: \"in/*.txt\" }}\nstages:\n  work:\n    foreach: items\n    run: |\n      {cmd}\n    outs: [\"out/${{item.stem}}.txt\"]\n  total:\n    deps: [work]\n    run: cat ${{deps}} > ${{out}}\n    outs: [total.txt]\n"
        ),
    );
}

#[test]
fn a_damaged_remote_object_is_caught_recomputed_and_repaired() {
    for b in backends() {
        let a = Ws::new();
        small_pipeline(&a, 6, "tr a-z A-Z < ${item} > ${out}");
        b.run(&a, "p.yaml", "write", &[]);
        let want = a.read("total.txt");
        // Flip one byte of one job's output, keeping its size.
        let lock: serde_json::Value = serde_json::from_str(&a.read("hangar.lock")).unwrap();
        let hash = lock["p.yaml"]["stages"]["work"]["work[in/002.txt]"]["outputs"]["out/002.txt"]
            .as_str()
            .unwrap_or_else(|| panic!("no hash in {lock}"))
            .to_string();
        let mut bytes = a.read("out/002.txt").into_bytes();
        bytes[0] ^= 0x20;
        b.put_object(&hash, bytes);

        let fresh = Ws::new();
        small_pipeline(&fresh, 6, "tr a-z A-Z < ${item} > ${out}");
        let r = b.run(&fresh, "p.yaml", "write", &[]);
        assert_eq!((count(&r, "ran"), count(&r, "pulled")), (1, 6), "[{}] {}\n{}", b.name(), r.stdout, r.stderr);
        assert!(r.stderr.contains("damaged"), "[{}] no warning: {}", b.name(), r.stderr);
        assert_eq!(r.json["remote"]["corrupt"].as_u64(), Some(1), "[{}]", b.name());
        assert_eq!(fresh.read("out/002.txt"), "ITEM 2\n", "[{}] the damaged bytes were published", b.name());
        assert_eq!(fresh.read("total.txt"), want, "[{}]", b.name());
        // The writer that recomputed it uploaded the good bytes again.
        let third = Ws::new();
        small_pipeline(&third, 6, "tr a-z A-Z < ${item} > ${out}");
        let r = b.run(&third, "p.yaml", "read", &[]);
        assert_eq!((count(&r, "ran"), count(&r, "pulled")), (0, 7), "[{}] {}\n{}", b.name(), r.stdout, r.stderr);
        assert_eq!(third.read("total.txt"), want, "[{}]", b.name());
    }
}

/// A local object that rotted after its job ran is never published: `push` hashes each
/// object as it sends it, fails that job (exit 1), leaves nothing of it on the remote (no
/// object, no record, no temporary), and pushes the others; a fresh workspace then runs
/// that job instead of pulling it.
#[test]
fn a_local_object_that_rotted_is_not_pushed() {
    for b in backends() {
        let a = Ws::new();
        small_pipeline(&a, 3, "tr a-z A-Z < ${item} > ${out}");
        assert_eq!(a.run_ok("p.yaml", &[]).ran(), 4);
        let lock: serde_json::Value = serde_json::from_str(&a.read("hangar.lock")).unwrap();
        let hash = lock["p.yaml"]["stages"]["work"]["work[in/001.txt]"]["outputs"]["out/001.txt"]
            .as_str()
            .unwrap_or_else(|| panic!("no hash in {lock}"))
            .to_string();
        let object = a.p(&format!("cache/objects/{}/{}", &hash[..2], &hash[2..]));
        let mut bytes = std::fs::read(&object).unwrap();
        bytes[0] ^= 0x20;
        std::fs::set_permissions(&object, std::os::unix::fs::PermissionsExt::from_mode(0o644)).unwrap();
        std::fs::write(&object, bytes).unwrap();

        let pushed = output(b.cmd(&a, &["push", "p.yaml", "--json"], "read"));
        assert_eq!(pushed.code, 1, "[{}] {}\n{}", b.name(), pushed.stdout, pushed.stderr);
        assert_eq!(
            (pushed.json["pushed"].as_u64(), pushed.json["failed"].as_u64()),
            (Some(3), Some(1)),
            "[{}] {}",
            b.name(),
            pushed.stdout
        );
        assert!(pushed.stderr.contains("is corrupt"), "[{}] {}", b.name(), pushed.stderr);
        if let Backend::File(d) = &b {
            let mut left = Vec::new();
            let mut stack = vec![d.path().to_path_buf()];
            while let Some(dir) = stack.pop() {
                for e in std::fs::read_dir(dir).unwrap().flatten() {
                    if e.path().is_dir() {
                        stack.push(e.path());
                    } else {
                        left.push(e.file_name().to_string_lossy().into_owned());
                    }
                }
            }
            assert!(!left.iter().any(|n| n.contains(&hash[2..]) || n.contains("hangar-push")), "[file] {left:?}");
        }
        let fresh = Ws::new();
        small_pipeline(&fresh, 3, "tr a-z A-Z < ${item} > ${out}");
        let r = b.run(&fresh, "p.yaml", "read", &[]);
        assert_eq!((count(&r, "ran"), count(&r, "pulled")), (1, 3), "[{}] {}\n{}", b.name(), r.stdout, r.stderr);
        assert_eq!(fresh.read("out/001.txt"), "ITEM 1\n", "[{}] the rotted bytes were published", b.name());
    }
}

/// A pipeline of two jobs whose outputs are each 20 MiB and a few bytes: three parts of
/// 8 MiB, the last one short.
fn large_pipeline(ws: &Ws) {
    ws.write("in/a.txt", "a\n");
    ws.write("in/b.txt", "b\n");
    ws.write(
        "p.yaml",
        "inputs:\n  items: { glob: \"in/*.txt\" }\nstages:\n  big:\n    foreach: items\n    run: yes ${item} | head -c 20971537 > ${out}\n    outs: [\"out/${item.stem}.bin\"]\n",
    );
}

/// Objects from 16 MiB move in parts (a multipart upload; ranged reads, several at once,
/// written in order): what arrives is byte for byte what left, and a damaged large object
/// on the remote is caught, recomputed and replaced as a small one is.
#[test]
fn large_objects_cross_the_remote_in_parts_whole_and_checked() {
    for b in backends() {
        let a = Ws::new();
        large_pipeline(&a);
        let r = b.run(&a, "p.yaml", "write", &[]);
        assert_eq!(r.json["remote"]["pushed_jobs"].as_u64(), Some(2), "[{}] {}\n{}", b.name(), r.stdout, r.stderr);
        let want = a.read("out/a.bin");
        assert_eq!(want.len(), 20971537);
        let fresh = Ws::new();
        large_pipeline(&fresh);
        let r = b.run(&fresh, "p.yaml", "read", &[]);
        assert_eq!((count(&r, "ran"), count(&r, "pulled")), (0, 2), "[{}] {}\n{}", b.name(), r.stdout, r.stderr);
        assert!(fresh.read("out/a.bin") == want && fresh.read("out/b.bin") == a.read("out/b.bin"), "[{}]", b.name());
        // The last byte of one object flipped on the remote, its size kept.
        let lock: serde_json::Value = serde_json::from_str(&a.read("hangar.lock")).unwrap();
        let hash =
            lock["p.yaml"]["stages"]["big"]["big[in/a.txt]"]["outputs"]["out/a.bin"].as_str().unwrap().to_string();
        let mut bytes = want.clone().into_bytes();
        *bytes.last_mut().unwrap() ^= 1;
        b.put_object(&hash, bytes);
        let third = Ws::new();
        large_pipeline(&third);
        let r = b.run(&third, "p.yaml", "write", &[]);
        assert_eq!((count(&r, "ran"), count(&r, "pulled")), (1, 1), "[{}] {}\n{}", b.name(), r.stdout, r.stderr);
        assert!(r.stderr.contains("damaged"), "[{}] no warning: {}", b.name(), r.stderr);
        assert!(third.read("out/a.bin") == want, "[{}] the damaged bytes were published", b.name());
        // The writer that recomputed it uploaded the good bytes again, in parts.
        let fourth = Ws::new();
        large_pipeline(&fourth);
        let r = b.run(&fourth, "p.yaml", "read", &[]);
        assert_eq!((count(&r, "ran"), count(&r, "pulled")), (0, 2), "[{}] {}\n{}", b.name(), r.stdout, r.stderr);
        assert!(fourth.read("out/a.bin") == want, "[{}]", b.name());
    }
}

#[test]
fn two_concurrent_writers_of_one_key_leave_one_valid_entry() {
    for b in backends() {
        // Not reproducible on purpose: the two writers' outputs differ.
        let cmd = "sleep 0.3; od -An -tx1 -N16 /dev/urandom > ${out}";
        let (w1, w2) = (Ws::new(), Ws::new());
        small_pipeline(&w1, 4, cmd);
        small_pipeline(&w2, 4, cmd);
        let spawn = |ws: &Ws| {
            let mut c = b.cmd(ws, &["run", "p.yaml", "--json"], "write");
            c.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped());
            c.spawn().unwrap()
        };
        let (c1, c2) = (spawn(&w1), spawn(&w2));
        for c in [c1, c2] {
            let out = c.wait_with_output().unwrap();
            assert!(out.status.success(), "[{}] {}", b.name(), String::from_utf8_lossy(&out.stderr));
        }
        let reader = Ws::new();
        small_pipeline(&reader, 4, cmd);
        let r = b.run(&reader, "p.yaml", "read", &[]);
        // Every job has one entry to pull; the aggregate too unless the entries that won
        // came from both writers (a combination neither computed: it runs here).
        let pulled_work = r.json["stages"]["work"]["pulled"].as_u64();
        assert_eq!(pulled_work, Some(4), "[{}] {}\n{}", b.name(), r.stdout, r.stderr);
        assert_eq!(count(&r, "ran") + count(&r, "pulled"), 5, "[{}] {}", b.name(), r.stdout);
        // Each job's bytes are one writer's, and the aggregate is made of what was pulled.
        let total = reader.read("total.txt");
        let mut joined = String::new();
        for i in 0..4 {
            let got = reader.read(&format!("out/{i:03}.txt"));
            let ours = [w1.read(&format!("out/{i:03}.txt")), w2.read(&format!("out/{i:03}.txt"))];
            assert!(ours.contains(&got), "[{}] job {i}: {got:?} is neither writer's {ours:?}", b.name());
            joined.push_str(&got);
        }
        assert_eq!(total, joined, "[{}] the aggregate is not made of the pulled outputs", b.name());
    }
}

/// A TCP forwarder to the S3 server that can be cut (every connection closed, the port
/// refusing new ones), to stop "the server" in the middle of a run.
struct Proxy {
    port: u16,
    cut: Arc<AtomicBool>,
}

impl Proxy {
    fn start(upstream: &str) -> Proxy {
        let upstream = upstream.trim_start_matches("http://").to_string();
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        let cut = Arc::new(AtomicBool::new(false));
        let c = cut.clone();
        listener.set_nonblocking(true).unwrap();
        std::thread::spawn(move || {
            let mut conns: Vec<std::net::TcpStream> = Vec::new();
            let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
            while !c.load(Ordering::Relaxed) && std::time::Instant::now() < deadline {
                match listener.accept() {
                    Ok((down, _)) => {
                        down.set_nonblocking(false).unwrap();
                        let Ok(up) = std::net::TcpStream::connect(&upstream) else { continue };
                        conns.push(down.try_clone().unwrap());
                        conns.push(up.try_clone().unwrap());
                        for (mut from, mut to) in [(down.try_clone().unwrap(), up.try_clone().unwrap()), (up, down)] {
                            std::thread::spawn(move || {
                                let _ = std::io::copy(&mut from, &mut to);
                                let _ = to.shutdown(std::net::Shutdown::Both);
                            });
                        }
                    }
                    Err(_) => std::thread::sleep(std::time::Duration::from_millis(5)),
                }
            }
            for s in conns {
                let _ = s.shutdown(std::net::Shutdown::Both);
            }
            // The listener drops here: the port refuses from now on.
        });
        Proxy { port, cut }
    }
}

#[test]
fn a_remote_that_dies_mid_run_or_refuses_the_credentials_costs_a_warning_not_a_result() {
    let Some(b) = backends().into_iter().find(|b| matches!(b, Backend::S3 { .. })) else { return };
    let Backend::S3 { endpoint, .. } = &b else { unreachable!() };

    // Killed in the middle: the first stage's one job stops the server, the ten after it
    // look up and push into nothing.
    let proxy = Proxy::start(endpoint);
    let via = b.via(&format!("http://127.0.0.1:{}", proxy.port));
    let ws = Ws::new();
    small_pipeline(&ws, 10, "tr a-z A-Z < ${item} > ${out}");
    let src = ws.read("p.yaml");
    let stop = ws.p("stop-the-server");
    ws.write(
        "p.yaml",
        &src.replace(
            "stages:\n",
            &format!(
                "stages:\n  first:\n    run: touch {} && sleep 1 && echo x > ${{out}}\n    outs: [first.txt]\n",
                stop.display()
            ),
        )
        .replace("    foreach: items\n", "    foreach: items\n    deps: [first]\n"),
    );
    let cut = proxy.cut.clone();
    let watcher = std::thread::spawn(move || {
        let t = std::time::Instant::now();
        while !stop.exists() && t.elapsed() < std::time::Duration::from_secs(60) {
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        cut.store(true, Ordering::Relaxed);
    });
    let t = std::time::Instant::now();
    let r = via.run(&ws, "p.yaml", "write", &[]);
    watcher.join().unwrap();
    assert_eq!(count(&r, "ran"), 12, "{}\n{}", r.stdout, r.stderr);
    assert!(r.stderr.contains("cannot be reached"), "no warning naming the remote: {}", r.stderr);
    assert!(r.stderr.contains(&b.url()), "the warning does not name {}: {}", b.url(), r.stderr);
    let failed =
        r.json["remote"]["lookups_failed"].as_u64().unwrap() + r.json["remote"]["push_failed"].as_u64().unwrap();
    assert!(failed >= 10, "{}", r.stdout);
    assert_eq!(ws.read("out/003.txt"), "ITEM 3\n");
    assert!(t.elapsed() < std::time::Duration::from_secs(60), "the dead remote cost {:?}", t.elapsed());

    // Wrong credentials: a run goes on with a warning that names the remote; an explicit
    // push is an error that does.
    let ws = Ws::new();
    small_pipeline(&ws, 2, "tr a-z A-Z < ${item} > ${out}");
    let mut c = b.cmd(&ws, &["run", "p.yaml", "--json"], "write");
    c.env("AWS_SECRET_ACCESS_KEY", "0".repeat(64));
    let r = output(c);
    assert_eq!((r.code, count(&r, "ran")), (0, 3), "{}\n{}", r.stdout, r.stderr);
    assert!(r.stderr.contains("refused the credentials") && r.stderr.contains(&b.url()), "{}", r.stderr);
    let mut c = b.cmd(&ws, &["push", "p.yaml"], "write");
    c.env("AWS_SECRET_ACCESS_KEY", "0".repeat(64));
    let r = output(c);
    assert_ne!(r.code, 0, "{}", r.stdout);
    assert!(r.stderr.contains("refused the credentials") && r.stderr.contains(&b.url()), "{}", r.stderr);

    // A remote that is not there at all: the same, and quickly.
    let dead = b.via("http://127.0.0.1:9");
    let ws = Ws::new();
    small_pipeline(&ws, 3, "tr a-z A-Z < ${item} > ${out}");
    let r = dead.run(&ws, "p.yaml", "read", &[]);
    assert_eq!(count(&r, "ran"), 4);
    assert!(r.stderr.contains("cannot be reached"), "{}", r.stderr);
}

#[test]
fn push_then_pull_moves_a_lock_entry_and_gc_keeps_only_what_it_names() {
    for b in backends() {
        let a = Ws::new();
        small_pipeline(&a, 3, "tr a-z A-Z < ${item} > ${out}");
        // Run without the remote, then push explicitly.
        let r = a.run_ok("p.yaml", &[]);
        assert_eq!(r.ran(), 4);
        let pushed = output(b.cmd(&a, &["push", "p.yaml", "--json"], "read"));
        assert_eq!(pushed.code, 0, "[{}] {}\n{}", b.name(), pushed.stdout, pushed.stderr);
        assert_eq!(pushed.json["pushed"].as_u64(), Some(4), "[{}] {}", b.name(), pushed.stdout);

        // A clone with the lockfile pulls the outputs without running anything; before,
        // `status` says what the remote could supply (the aggregate too: the remote's
        // records give its upstream outputs, so its key is known).
        let c = Ws::new();
        small_pipeline(&c, 3, "tr a-z A-Z < ${item} > ${out}");
        let st = output(b.cmd(&c, &["status", "p.yaml", "--json"], "read"));
        assert_eq!(st.code, 0, "[{}] {}\n{}", b.name(), st.stdout, st.stderr);
        assert_eq!(st.json["stages"]["work"]["pullable"].as_u64(), Some(3), "[{}] {}", b.name(), st.stdout);
        assert_eq!(st.json["stages"]["total"]["pullable"].as_u64(), Some(1), "[{}] {}", b.name(), st.stdout);
        assert_eq!(st.json["up_to_date"], false, "[{}] {}", b.name(), st.stdout);
        assert!(!c.p("out/001.txt").exists(), "[{}] status placed outputs", b.name());
        std::fs::copy(a.p("hangar.lock"), c.p("hangar.lock")).unwrap();
        let pulled = output(b.cmd(&c, &["pull", "p.yaml", "--only", "work", "--json"], "read"));
        assert_eq!(pulled.code, 0, "[{}] {}\n{}", b.name(), pulled.stdout, pulled.stderr);
        assert_eq!(pulled.json["pulled"].as_u64(), Some(3), "[{}] {}", b.name(), pulled.stdout);
        assert_eq!(c.read("out/001.txt"), "ITEM 1\n");
        assert!(!c.p("total.txt").exists(), "[{}] --only work pulled the aggregate too", b.name());
        assert_eq!(c.run_ok("p.yaml", &[]).ran(), 1, "[{}] only the aggregate was left to run", b.name());

        // The pipeline changes; gc --remote keeps what the new lock entry names.
        small_pipeline(&a, 2, "tr a-z A-Z < ${item} > ${out}");
        std::fs::remove_file(a.p("in/002.txt")).ok();
        let r = b.run(&a, "p.yaml", "write", &[]);
        assert_eq!(r.ran(), 1, "[{}] only the aggregate: {}", b.name(), r.stdout);
        let gc = |dry: bool| {
            let url = b.url();
            let mut args = vec!["gc", "--remote", &url, "--keep", "p.yaml", "--grace-s", "0", "--json"];
            if dry {
                args.push("--dry-run");
            }
            output(b.bare(&a, &args))
        };
        let dry = gc(true);
        assert_eq!(dry.code, 0, "[{}] {}\n{}", b.name(), dry.stdout, dry.stderr);
        assert_eq!(dry.json["records_removed"].as_u64(), Some(2), "[{}] {}", b.name(), dry.stdout);
        let real = gc(false);
        assert_eq!(real.json["records_removed"].as_u64(), Some(2), "[{}] {}", b.name(), real.stdout);
        assert_eq!(real.json["records_kept"].as_u64(), Some(3), "[{}] {}", b.name(), real.stdout);
        // `gc --remote` without a URL takes the configured one.
        let mut c = b.bare(&a, &["gc", "--remote", "--grace-s", "0", "--dry-run", "--json", "--keep", "p.yaml"]);
        c.env("HANGAR_REMOTE", b.url());
        let again = output(c);
        assert_eq!(
            again.json["records_removed"].as_u64(),
            Some(0),
            "[{}] {}\n{}",
            b.name(),
            again.stdout,
            again.stderr
        );
        assert_eq!(again.json["records_kept"].as_u64(), Some(3), "[{}]", b.name());
        // What is kept still pulls.
        let d = Ws::new();
        small_pipeline(&d, 2, "tr a-z A-Z < ${item} > ${out}");
        let r = b.run(&d, "p.yaml", "read", &[]);
        assert_eq!((count(&r, "ran"), count(&r, "pulled")), (0, 3), "[{}] {}", b.name(), r.stdout);
    }
}
