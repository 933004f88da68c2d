//! A temporary workspace driven through the real `hangar` binary.
#![allow(dead_code)]

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub struct Ws {
    pub dir: tempfile::TempDir,
}

pub struct Run {
    pub code: i32,
    pub stdout: String,
    pub stderr: String,
    pub json: Value,
}

impl Run {
    pub fn ran(&self) -> u64 {
        self.json["jobs"]["ran"].as_u64().unwrap_or_else(|| panic!("no jobs.ran in {}\n{}", self.stdout, self.stderr))
    }
    pub fn stage(&self, name: &str, what: &str) -> u64 {
        self.json["stages"][name][what].as_u64().unwrap_or_else(|| panic!("no stages.{name}.{what} in {}", self.stdout))
    }
}

impl Ws {
    pub fn new() -> Ws {
        Ws { dir: tempfile::tempdir().unwrap() }
    }

    pub fn path(&self) -> &Path {
        self.dir.path()
    }

    pub fn p(&self, rel: &str) -> PathBuf {
        self.dir.path().join(rel)
    }

    pub fn write(&self, rel: &str, text: &str) {
        let p = self.p(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        // Replace rather than truncate: outputs are hard links to read-only objects.
        let _ = std::fs::remove_file(&p);
        std::fs::write(p, text).unwrap();
    }

    pub fn read(&self, rel: &str) -> String {
        std::fs::read_to_string(self.p(rel)).unwrap_or_else(|e| panic!("cannot read {rel}: {e}"))
    }

    pub fn cmd(&self, args: &[&str]) -> Command {
        let mut c = Command::new(env!("CARGO_BIN_EXE_hangar"));
        c.current_dir(self.path()).args(args).env_remove("HANGAR_CACHE");
        c
    }

    /// Starts `hangar` in the background, output discarded.
    pub fn spawn(&self, args: &[&str]) -> std::process::Child {
        self.cmd(args).stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null()).spawn().unwrap()
    }

    /// Waits (at most 10 s) until `rel` exists.
    pub fn wait_for(&self, rel: &str) {
        let t = std::time::Instant::now();
        while !self.p(rel).exists() && t.elapsed() < std::time::Duration::from_secs(10) {
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }

    pub fn hangar(&self, args: &[&str]) -> Run {
        let out: Output = self.cmd(args).output().unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        let json = serde_json::from_str(stdout.trim()).unwrap_or(Value::Null);
        Run { code: out.status.code().unwrap_or(-1), stdout, stderr, json }
    }

    /// `hangar run <pipeline> --json`, which must succeed.
    pub fn run_ok(&self, pipeline: &str, extra: &[&str]) -> Run {
        let mut args = vec!["run", pipeline, "--json"];
        args.extend_from_slice(extra);
        let r = self.hangar(&args);
        assert_eq!(r.code, 0, "hangar run failed:\n{}\n{}", r.stdout, r.stderr);
        r
    }
}

/// A workspace with a two-stage chain over `in.txt` (`hello`): `a` upper-cases it into
/// `build/a.txt`, `b` doubles that into `build/b.txt`.
pub fn chain_ws() -> Ws {
    let ws = Ws::new();
    ws.write("in.txt", "hello\n");
    ws.write(
        "p.yaml",
        "stages:\n  a:\n    deps: [in.txt]\n    run: tr a-z A-Z < in.txt > ${out}\n    outs: [build/a.txt]\n  b:\n    deps: [build/a.txt]\n    run: cat build/a.txt build/a.txt > ${out}\n    outs: [build/b.txt]\n",
    );
    ws
}

/// Hangar's temporaries left under `dir` (the cache left out): files or folders built
/// beside their targets (`.NAME.hangar-*`) and reports' (`.NAME.tmp-*`). None may survive
/// a completing command.
pub fn temporaries(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') && (name.contains(".hangar-") || name.contains(".tmp-")) {
                out.push(e.path());
            }
            if e.file_type().unwrap().is_dir() && name != "cache" {
                stack.push(e.path());
            }
        }
    }
    out
}

/// Copies the folder `from` to `to` (created), recursively.
pub fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            copy_tree(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

/// A UV sphere whose faces are labelled by the side of x = 0 their centroid lies on.
pub fn labelled_sphere(n: usize) -> String {
    let mut v = Vec::new();
    let mut s = String::from("# sphere\n");
    v.push([0.0, 0.0, 1.0]);
    for i in 1..n {
        let th = std::f64::consts::PI * i as f64 / n as f64;
        for j in 0..2 * n {
            let ph = std::f64::consts::PI * j as f64 / n as f64;
            v.push([th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()]);
        }
    }
    v.push([0.0, 0.0, -1.0]);
    for p in &v {
        s.push_str(&format!("v {} {} {}\n", p[0], p[1], p[2]));
    }
    let m = 2 * n;
    let ring = |i: usize, j: usize| 2 + (i - 1) * m + (j % m);
    let mut faces: Vec<[usize; 3]> = Vec::new();
    for j in 0..m {
        faces.push([1, ring(1, j), ring(1, j + 1)]);
        faces.push([v.len(), ring(n - 1, j + 1), ring(n - 1, j)]);
    }
    for i in 1..n - 1 {
        for j in 0..m {
            faces.push([ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)]);
            faces.push([ring(i, j), ring(i + 1, j + 1), ring(i, j + 1)]);
        }
    }
    let cx = |f: &[usize; 3]| f.iter().map(|&k| v[k - 1][0]).sum::<f64>() / 3.0;
    for (name, pos) in [("left", false), ("right", true)] {
        s.push_str(&format!("g {name}\n"));
        for f in faces.iter().filter(|f| (cx(f) > 0.0) == pos) {
            s.push_str(&format!("f {} {} {}\n", f[0], f[1], f[2]));
        }
    }
    s
}

/// A small tmpfs, unmounted on drop; `None` where this process may not mount (not root).
pub struct SmallDisk {
    pub dir: tempfile::TempDir,
}

impl SmallDisk {
    pub fn new(size: &str) -> Option<SmallDisk> {
        let dir = tempfile::tempdir().unwrap();
        let ok = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir.path())
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        ok.then_some(SmallDisk { dir })
    }
    pub fn grow(&self, size: &str) {
        let ok = std::process::Command::new("mount")
            .args(["-o", &format!("remount,size={size}")])
            .arg(self.dir.path())
            .status();
        assert!(ok.unwrap().success());
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg("-l").arg(self.dir.path()).status();
    }
}

/// The DOM of `index` once loaded in headless Chromium, which must have marked it `ok`;
/// `None` when Chromium is not installed (and HANGAR_TEST_CHROMIUM not set).
pub fn load_in_chromium(index: &Path) -> Option<String> {
    let chromium = ["/usr/bin/chromium", "/usr/bin/chromium-browser"].into_iter().map(Path::new).find(|p| p.exists());
    let Some(chromium) = chromium else {
        assert!(std::env::var_os("HANGAR_TEST_CHROMIUM").is_none(), "HANGAR_TEST_CHROMIUM is set but no chromium");
        eprintln!("note: chromium not installed; the report's browser check is skipped");
        return None;
    };
    let profile = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--virtual-time-budget=10000",
            "--window-size=1280,900",
            "--dump-dom",
        ])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .arg(format!("file://{}", index.display()))
        .output()
        .unwrap();
    let dom = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "chromium failed: {}", String::from_utf8_lossy(&out.stderr));
    assert!(dom.contains("data-report=\"ok\""), "the page reported errors: {}", &dom[..dom.len().min(600)]);
    Some(dom.into_owned())
}
