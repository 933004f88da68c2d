//! Standard output for every command. `println!` panics when stdout is gone ("failed
//! printing to stdout", exit 101 under `hangar log | head -1`); these macros never do. The
//! first write error is kept and every later write skipped; [`finish`] flushes and hands it
//! to `cli::main`, which decides the exit: a closed pipe (EPIPE: the reader had enough) is
//! not the command's failure, so the command's own exit code stands and nothing is said; any
//! other error (ENOSPC on `> /dev/full`) is an error message on stderr and exit 2. Control
//! characters other than newline and tab are written as visible escapes.

use std::io::Write;
use std::sync::Mutex;

static FAILED: Mutex<Option<std::io::Error>> = Mutex::new(None);

/// Writes to stdout unless an earlier write failed.
pub fn write_fmt(args: std::fmt::Arguments<'_>) {
    let mut failed = FAILED.lock().unwrap_or_else(|e| e.into_inner());
    if failed.is_some() {
        return;
    }
    // Names and values from files, remotes and run records are printed: never a raw
    // control character (a run named with terminal escapes must not drive the terminal).
    let text = match args.as_str() {
        Some(s) => std::borrow::Cow::Borrowed(s),
        None => std::borrow::Cow::Owned(args.to_string()),
    };
    if let Err(e) = std::io::stdout().lock().write_all(hangar_util::text::terminal_safe(&text).as_bytes()) {
        *failed = Some(e);
    }
}

/// Flushes stdout; the first error of any write, if one failed.
pub fn finish() -> Option<std::io::Error> {
    let mut failed = FAILED.lock().unwrap_or_else(|e| e.into_inner());
    if failed.is_none() {
        if let Err(e) = std::io::stdout().lock().flush() {
            *failed = Some(e);
        }
    }
    failed.take()
}

/// `print!` that never panics (see the module doc).
macro_rules! out {
    ($($arg:tt)*) => {
        $crate::cli::out::write_fmt(format_args!($($arg)*))
    };
}

/// `println!` that never panics (see the module doc).
macro_rules! outln {
    () => {
        $crate::cli::out::write_fmt(format_args!("\n"))
    };
    ($($arg:tt)*) => {
        $crate::cli::out::write_fmt(format_args!("{}\n", format_args!($($arg)*)))
    };
}
