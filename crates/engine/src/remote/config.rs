//! Which remote, and how it is used: the URL and mode from the command line or the
//! environment (resolved by the CLI), else the workspace's `.hangar.yaml`, else the user's
//! `~/.config/hangar/config.yaml`; and the object store a URL names. Credentials never come
//! from these files: S3 takes the usual `AWS_*` variables, or `AWS_PROFILE`'s entry in
//! `~/.aws/credentials` (and its region and endpoint in `~/.aws/config`).

use super::RemoteError;
use hangar_util::text::redact_credentials;
use object_store::aws::AmazonS3Builder;
use object_store::local::LocalFileSystem;
use object_store::{BackoffConfig, ClientOptions, ObjectStore, RetryConfig};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

/// How this machine uses the remote: laptops read, CI writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RemoteMode {
    /// Look jobs up in the remote; never upload.
    #[default]
    Read,
    /// Read, and upload every job that runs here.
    Write,
    /// Ignore the remote.
    Off,
}

impl std::str::FromStr for RemoteMode {
    type Err = String;
    fn from_str(s: &str) -> Result<RemoteMode, String> {
        match s {
            "read" => Ok(RemoteMode::Read),
            "write" => Ok(RemoteMode::Write),
            "off" => Ok(RemoteMode::Off),
            other => Err(format!("unknown remote mode `{other}` (expected `read`, `write` or `off`)")),
        }
    }
}

impl std::fmt::Display for RemoteMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            RemoteMode::Read => "read",
            RemoteMode::Write => "write",
            RemoteMode::Off => "off",
        })
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct RemoteConfig {
    pub url: String,
    pub mode: RemoteMode,
    /// Where it was configured (`--remote`, a file's path), for messages.
    pub from: String,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    remote: Option<FileRemote>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileRemote {
    url: String,
    #[serde(default)]
    mode: Option<RemoteMode>,
}

/// A config file that cannot be used: its path, the place and what is wrong.
#[derive(Debug, thiserror::Error)]
#[error("{file}{at}: {message}")]
pub struct ConfigFileError {
    pub file: String,
    pub at: String,
    pub message: String,
}

impl hangar_util::hint::Hint for ConfigFileError {
    fn hint(&self) -> Option<String> {
        Some(
            "a remote config reads `remote: { url: s3://bucket/prefix, mode: read }` (mode: read, write or off)".into(),
        )
    }
}

/// The workspace's config file.
pub(crate) fn workspace_file(ws: &Path) -> PathBuf {
    ws.join(".hangar.yaml")
}

/// The user's config file: `$XDG_CONFIG_HOME/hangar/config.yaml`, else under `~/.config`.
pub(crate) fn user_file() -> Option<PathBuf> {
    let base = std::env::var_os("XDG_CONFIG_HOME")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".config")))?;
    Some(base.join("hangar").join("config.yaml"))
}

/// The remote in effect: `url`/`mode` as given on the command line or in the environment
/// win, then the workspace's file, then the user's. `None` without a URL anywhere.
pub fn resolve(
    url: Option<&str>,
    mode: Option<RemoteMode>,
    ws: &Path,
) -> Result<Option<RemoteConfig>, ConfigFileError> {
    let mut cfg = match url {
        Some(u) => Some(RemoteConfig { url: u.to_string(), mode: RemoteMode::default(), from: "--remote".into() }),
        None => {
            let mut found = None;
            for file in [Some(workspace_file(ws)), user_file()].into_iter().flatten() {
                found = read_file(&file)?;
                if found.is_some() {
                    break;
                }
            }
            found
        }
    };
    if let (Some(c), Some(m)) = (cfg.as_mut(), mode) {
        c.mode = m;
    }
    Ok(cfg)
}

fn read_file(path: &Path) -> Result<Option<RemoteConfig>, ConfigFileError> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(None) };
    // An empty file (or one of comments) marks a workspace and configures nothing.
    if text.lines().all(|l| l.trim().is_empty() || l.trim_start().starts_with('#')) {
        return Ok(None);
    }
    let err = |at: String, message: String| ConfigFileError { file: path.display().to_string(), at, message };
    let parsed: File = hangar_util::yaml::from_str(&text).map_err(|e| {
        let at = match (e.line, e.path.is_empty()) {
            (Some(l), true) => format!(":{l}"),
            (Some(l), false) => format!(":{l}: field `{}`", e.path),
            (None, _) if !e.path.is_empty() => format!(": field `{}`", e.path),
            _ => String::new(),
        };
        err(at, e.message)
    })?;
    Ok(parsed.remote.map(|r| RemoteConfig {
        url: r.url,
        mode: r.mode.unwrap_or_default(),
        from: path.display().to_string(),
    }))
}

/// Bounded retries with backoff: a dead remote costs a few seconds per request at most,
/// and the breaker stops asking after a few of those.
fn retry() -> RetryConfig {
    RetryConfig {
        backoff: BackoffConfig {
            init_backoff: Duration::from_millis(50),
            max_backoff: Duration::from_secs(1),
            base: 2.0,
        },
        max_retries: 2,
        retry_timeout: Duration::from_secs(10),
    }
}

/// The store a URL names, the prefix of every path inside it, and for a `file://` remote
/// its folder (read entries are checked to be regular files there first).
pub(crate) type Built = (Arc<dyn ObjectStore>, String, Option<PathBuf>);

/// Builds the store `url` names (see [`Built`]).
pub(crate) fn build_store(url: &str) -> Result<Built, RemoteError> {
    let bad = |message: String, help: &str| RemoteError::Config {
        url: redact_credentials(url).into_owned(),
        message: redact_credentials(&message).into_owned(),
        help: help.into(),
    };
    if let Some(rest) = url.strip_prefix("file://") {
        let path = Path::new(rest);
        if !path.is_absolute() {
            return Err(bad("a file:// remote needs an absolute path".into(), "write it as file:///shared/lab-cache"));
        }
        std::fs::create_dir_all(path)
            .map_err(|e| bad(format!("cannot create {}: {e}", path.display()), "use a folder this user can write"))?;
        let store = LocalFileSystem::new_with_prefix(path)
            .map_err(|e| bad(e.to_string(), "use a folder this user can read"))?;
        return Ok((Arc::new(store), String::new(), Some(path.to_path_buf())));
    }
    if let Some(rest) = url.strip_prefix("s3://") {
        let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
        if bucket.is_empty() {
            return Err(bad("no bucket".into(), "write it as s3://bucket/prefix"));
        }
        let mut b = AmazonS3Builder::from_env().with_bucket_name(bucket).with_retry(retry()).with_client_options(
            ClientOptions::new().with_connect_timeout(Duration::from_secs(3)).with_timeout(Duration::from_secs(60)),
        );
        b = apply_profile(b);
        let endpoint_is_http = std::env::var("AWS_ENDPOINT_URL")
            .or_else(|_| std::env::var("AWS_ENDPOINT"))
            .is_ok_and(|e| e.starts_with("http://"));
        if endpoint_is_http {
            b = b.with_allow_http(true);
        }
        let store = b.build().map_err(|e| {
            bad(e.to_string(), "set AWS_REGION (and AWS_ENDPOINT_URL for a server other than AWS) and credentials")
        })?;
        return Ok((Arc::new(store), prefix.trim_matches('/').to_string(), None));
    }
    Err(bad(
        "unsupported scheme".into(),
        "use s3://bucket/prefix (any S3-compatible server) or file:///absolute/folder",
    ))
}

/// Credentials, region and endpoint of `AWS_PROFILE` (default `default`) from the shared
/// files, for whatever the environment does not already set.
fn apply_profile(mut b: AmazonS3Builder) -> AmazonS3Builder {
    use object_store::aws::AmazonS3ConfigKey as K;
    let profile = std::env::var("AWS_PROFILE").unwrap_or_else(|_| "default".into());
    let home = std::env::var_os("HOME").map(PathBuf::from).unwrap_or_default();
    let creds = std::env::var_os("AWS_SHARED_CREDENTIALS_FILE")
        .map(PathBuf::from)
        .unwrap_or_else(|| home.join(".aws/credentials"));
    let config = std::env::var_os("AWS_CONFIG_FILE").map(PathBuf::from).unwrap_or_else(|| home.join(".aws/config"));
    let unset = |v: &str| std::env::var_os(v).is_none();
    if unset("AWS_ACCESS_KEY_ID") {
        let section = ini_section(&creds, &profile);
        for (name, key) in [
            ("aws_access_key_id", K::AccessKeyId),
            ("aws_secret_access_key", K::SecretAccessKey),
            ("aws_session_token", K::Token),
        ] {
            if let Some(v) = section.iter().find(|(k, _)| k == name) {
                b = b.with_config(key, &v.1);
            }
        }
    }
    let header = if profile == "default" { profile.clone() } else { format!("profile {profile}") };
    let section = ini_section(&config, &header);
    if unset("AWS_REGION") && unset("AWS_DEFAULT_REGION") {
        if let Some(v) = section.iter().find(|(k, _)| k == "region") {
            b = b.with_region(&v.1);
        }
    }
    if unset("AWS_ENDPOINT_URL") && unset("AWS_ENDPOINT") {
        if let Some(v) = section.iter().find(|(k, _)| k == "endpoint_url") {
            b = b.with_endpoint(&v.1).with_allow_http(v.1.starts_with("http://"));
        }
    }
    b
}

/// The `key = value` lines of `[name]` in an INI file (empty when either is missing).
fn ini_section(path: &Path, name: &str) -> Vec<(String, String)> {
    let Ok(text) = std::fs::read_to_string(path) else { return vec![] };
    let mut inside = false;
    let mut out = Vec::new();
    for line in text.lines().map(str::trim) {
        if line.starts_with('[') && line.ends_with(']') {
            inside = line[1..line.len() - 1].trim() == name;
        } else if inside {
            if let Some((k, v)) = line.split_once('=') {
                out.push((k.trim().to_string(), v.trim().to_string()));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flag_wins_over_files_and_files_give_the_mode() {
        let ws = tempfile::tempdir().unwrap();
        assert_eq!(read_file(&workspace_file(ws.path())).unwrap(), None);
        std::fs::write(workspace_file(ws.path()), "remote:\n  url: file:///tmp/lab\n  mode: write\n").unwrap();
        let c = resolve(None, None, ws.path()).unwrap().unwrap();
        assert_eq!((c.url.as_str(), c.mode), ("file:///tmp/lab", RemoteMode::Write));
        let c = resolve(Some("s3://b/p"), None, ws.path()).unwrap().unwrap();
        assert_eq!((c.url.as_str(), c.mode, c.from.as_str()), ("s3://b/p", RemoteMode::Read, "--remote"));
        let c = resolve(None, Some(RemoteMode::Off), ws.path()).unwrap().unwrap();
        assert_eq!(c.mode, RemoteMode::Off);
    }

    #[test]
    fn an_empty_or_comment_only_file_configures_nothing() {
        let ws = tempfile::tempdir().unwrap();
        for text in ["", "# the workspace root\n\n"] {
            std::fs::write(workspace_file(ws.path()), text).unwrap();
            assert_eq!(read_file(&workspace_file(ws.path())).unwrap(), None, "{text:?}");
        }
    }

    #[test]
    fn a_bad_config_file_names_file_line_and_field() {
        let ws = tempfile::tempdir().unwrap();
        std::fs::write(workspace_file(ws.path()), "remote:\n  url: file:///x\n  mood: read\n").unwrap();
        let e = resolve(None, None, ws.path()).unwrap_err().to_string();
        assert!(e.contains(".hangar.yaml:3") && e.contains("mood"), "{e}");
    }

    #[test]
    fn urls_are_checked() {
        let e = build_store("ftp://x").err().unwrap();
        let hint = hangar_util::hint::Hint::hint(&e).unwrap_or_default();
        assert!(e.to_string().contains("unsupported scheme") && hint.contains("s3://"), "{e} / {hint}");
        let e = build_store("file://relative/x").err().unwrap().to_string();
        assert!(e.contains("absolute"), "{e}");
    }

    #[test]
    fn profile_sections_are_read() {
        let d = tempfile::tempdir().unwrap();
        let f = d.path().join("credentials");
        std::fs::write(&f, "[default]\naws_access_key_id = A\n[lab]\naws_access_key_id = B\n").unwrap();
        assert_eq!(ini_section(&f, "lab"), vec![("aws_access_key_id".to_string(), "B".to_string())]);
        assert!(ini_section(&f, "none").is_empty());
    }
}
