//! Managed Python environments: a venv per (requirements content, interpreter version),
//! under `cache/envs/<hash>/` (or `$HANGAR_ENV_DIR`), created on first use and reused
//! after. Jobs that need the same environment wait for one creation (in one process through
//! a once-cell, across processes through a `flock` on `<root>/<name>.lock`). An environment is
//! usable only once its completion marker is written, last: a half-created one (a killed
//! run, a failed install) is removed and made again, never used.

use std::collections::HashMap;
use std::io;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex};
use tokio::sync::OnceCell;

const MARKER: &str = ".hangar-env-complete";

/// Why an environment cannot be identified or made. Cloneable: every job waiting on one
/// creation gets its error.
#[derive(Debug, Clone, thiserror::Error)]
pub enum EnvError {
    #[error("`{python}` is not on PATH, and this stage needs a Python environment: install Python 3 with its venv module (Debian: apt-get install python3 python3-venv), or set HANGAR_PYTHON to an interpreter")]
    NoInterpreter { python: String },
    #[error("`{python} --version` failed: {stderr}")]
    Version { python: String, stderr: String },
    #[error("cannot run `{what}`: {source}")]
    Spawn { what: String, source: Arc<io::Error> },
    #[error("cannot {what} {}: {source}", path.display())]
    Io { what: &'static str, path: PathBuf, source: Arc<io::Error> },
    #[error("`{python} -m venv` failed{hint}:\n{tail}")]
    Venv { python: String, hint: &'static str, tail: String },
    #[error("cannot run pip in {}: {source}", dir.display())]
    PipSpawn { dir: PathBuf, source: Arc<io::Error> },
    #[error("pip install -r {} failed; check the pins in that file and that the package index is reachable:\n{tail}", requirements.display())]
    Pip { requirements: PathBuf, tail: String },
    #[error("environment creation panicked: {0}")]
    Panicked(String),
}

fn io_err<'a>(what: &'static str, path: &'a Path) -> impl FnOnce(io::Error) -> EnvError + 'a {
    move |e| EnvError::Io { what, path: path.to_path_buf(), source: Arc::new(e) }
}

/// The interpreter environments are made from: `$HANGAR_PYTHON` or `python3`.
pub fn interpreter() -> String {
    std::env::var("HANGAR_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// `python3 --version` of the interpreter, or a message saying what to do.
pub fn interpreter_version(python: &str) -> Result<String, EnvError> {
    match Command::new(python).arg("--version").output() {
        Ok(o) if o.status.success() => {
            let v = String::from_utf8_lossy(&o.stdout).trim().to_string();
            let v = if v.is_empty() { String::from_utf8_lossy(&o.stderr).trim().to_string() } else { v };
            Ok(v)
        }
        Ok(o) => Err(EnvError::Version {
            python: python.to_string(),
            stderr: String::from_utf8_lossy(&o.stderr).trim().to_string(),
        }),
        Err(e) if e.kind() == io::ErrorKind::NotFound => Err(EnvError::NoInterpreter { python: python.to_string() }),
        Err(e) => Err(EnvError::Spawn { what: python.to_string(), source: Arc::new(e) }),
    }
}

/// The identity of an environment (64 hex digits): interpreter version, platform and
/// requirements content.
pub fn env_hash(version: &str, requirements: &[u8]) -> String {
    let mut h = blake3::Hasher::new();
    h.update(b"hangar-pyenv-v1\0");
    h.update(version.as_bytes());
    h.update(b"\0");
    h.update(std::env::consts::OS.as_bytes());
    h.update(std::env::consts::ARCH.as_bytes());
    h.update(b"\0");
    h.update(requirements);
    h.finalize().to_hex().to_string()
}

/// One environment's creation, awaited by every job that needs it.
type EnvCell = OnceCell<Result<PathBuf, EnvError>>;

pub struct EnvManager {
    root: PathBuf,
    python: String,
    quiet: bool,
    cells: Mutex<HashMap<String, Arc<EnvCell>>>,
}

impl EnvManager {
    pub fn new(root: PathBuf, quiet: bool) -> EnvManager {
        EnvManager { root, python: interpreter(), quiet, cells: Mutex::new(HashMap::new()) }
    }

    /// The default root: `$HANGAR_ENV_DIR`, else `<cache>/envs`.
    pub fn default_root(cache_dir: &Path) -> PathBuf {
        std::env::var_os("HANGAR_ENV_DIR").map(PathBuf::from).unwrap_or_else(|| cache_dir.join("envs"))
    }

    /// The environment `hash` built from `requirements`, creating it once.
    pub async fn ensure(&self, hash: &str, requirements: &Path) -> Result<PathBuf, EnvError> {
        let cell = self.cells.lock().expect("env cells").entry(hash.to_string()).or_default().clone();
        let (root, python, quiet, hash, req) =
            (self.root.clone(), self.python.clone(), self.quiet, hash.to_string(), requirements.to_path_buf());
        cell.get_or_init(|| async move {
            tokio::task::spawn_blocking(move || create(&root, &python, &hash, &req, quiet))
                .await
                .unwrap_or_else(|e| Err(EnvError::Panicked(e.to_string())))
        })
        .await
        .clone()
    }
}

/// Whether `dir` is a complete environment.
pub fn is_complete(dir: &Path) -> bool {
    dir.join(MARKER).is_file()
}

fn tail(text: &str, n: usize) -> String {
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    lines[lines.len().saturating_sub(n)..].iter().map(|l| format!("  | {l}")).collect::<Vec<_>>().join("\n")
}

/// An exclusive `flock` on `path`, held until dropped (or the process dies: a killed
/// creator never leaves the lock taken).
struct FileLock(std::fs::File);

impl FileLock {
    fn acquire(path: &Path) -> Result<FileLock, EnvError> {
        use std::os::fd::AsRawFd;
        let f = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(path)
            .map_err(io_err("open", path))?;
        // SAFETY: flock on a file descriptor this File owns for the lock's lifetime.
        if unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX) } != 0 {
            return Err(io_err("lock", path)(io::Error::last_os_error()));
        }
        Ok(FileLock(f))
    }
}

impl Drop for FileLock {
    fn drop(&mut self) {
        use std::os::fd::AsRawFd;
        // SAFETY: as above; unlocking a descriptor we hold.
        unsafe { libc::flock(self.0.as_raw_fd(), libc::LOCK_UN) };
    }
}

fn create(root: &Path, python: &str, hash: &str, requirements: &Path, quiet: bool) -> Result<PathBuf, EnvError> {
    // A short prefix names the directory: readable paths, and still unique in practice.
    let name = &hash[..hash.len().min(16)];
    let dir = root.join(name);
    if is_complete(&dir) {
        return Ok(dir);
    }
    std::fs::create_dir_all(root).map_err(io_err("create", root))?;
    // Other hangar processes sharing this root (parallel runs, Slurm nodes) wait here
    // rather than install into, or delete, a directory another one is filling.
    let _lock = FileLock::acquire(&root.join(format!("{name}.lock")))?;
    if is_complete(&dir) {
        return Ok(dir);
    }
    if dir.exists() {
        // Left by a killed run or a failed install: never reused.
        std::fs::remove_dir_all(&dir).map_err(io_err("remove the incomplete environment", &dir))?;
    }
    if !quiet {
        hangar_util::errln!(
            "hangar: creating the Python environment for {} in {} (first use: pip install may take a few minutes)",
            requirements.display(),
            dir.display()
        );
    }
    let started = std::time::Instant::now();
    let venv = Command::new(python)
        .args(["-m", "venv"])
        .arg(&dir)
        .output()
        .map_err(|e| EnvError::Spawn { what: format!("{python} -m venv"), source: Arc::new(e) })?;
    if !venv.status.success() {
        let _ = std::fs::remove_dir_all(&dir);
        let err = String::from_utf8_lossy(&venv.stderr).into_owned() + &String::from_utf8_lossy(&venv.stdout);
        let hint = if err.contains("ensurepip") {
            " (the venv module is missing: Debian: apt-get install python3-venv)"
        } else {
            ""
        };
        return Err(EnvError::Venv { python: python.to_string(), hint, tail: tail(&err, 8) });
    }
    let pip = Command::new(dir.join("bin/python"))
        .args(["-m", "pip", "install", "--disable-pip-version-check", "--no-input", "-r"])
        .arg(requirements)
        .output()
        .map_err(|e| EnvError::PipSpawn { dir: dir.clone(), source: Arc::new(e) })?;
    let log = String::from_utf8_lossy(&pip.stdout).into_owned() + &String::from_utf8_lossy(&pip.stderr);
    if !pip.status.success() {
        let _ = std::fs::remove_dir_all(&dir);
        return Err(EnvError::Pip { requirements: requirements.to_path_buf(), tail: tail(&log, 12) });
    }
    let _ = std::fs::write(dir.join(".hangar-install.log"), &log);
    let marker = serde_json::json!({ "python": python, "requirements": requirements, "seconds": started.elapsed().as_secs_f64() });
    let tmp = dir.join(format!("{MARKER}.tmp"));
    std::fs::write(&tmp, marker.to_string())
        .and_then(|_| std::fs::rename(&tmp, dir.join(MARKER)))
        .map_err(io_err("finish", &dir))?;
    if !quiet {
        hangar_util::errln!("hangar: Python environment ready in {:.0}s", started.elapsed().as_secs_f64());
    }
    Ok(dir)
}
