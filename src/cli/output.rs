//! The folders domain commands write into (`variants --out`, `predict -o`, `rules settings
//! -o`): checked before anything is written (new, empty, or made by hangar, and holding
//! none of the command's inputs), and marked as hangar's after (`hangar_util::output_dir`).

use super::error::CliError;
use hangar_util::output_dir;
use std::path::Path;

/// Runs `write` into `out` if `out` may receive hangar's files, then marks what is there.
pub fn write_into<T>(
    out: &Path,
    protected: &[&Path],
    write: impl FnOnce() -> Result<T, CliError>,
) -> Result<T, CliError> {
    output_dir::check(out, protected).map_err(|e| CliError::from_hinted("output_dir", &e))?;
    let r = write()?;
    if out.is_dir() {
        output_dir::mark(out).map_err(|e| CliError::new("io", format!("cannot write {}: {e}", out.display())))?;
    }
    Ok(r)
}
