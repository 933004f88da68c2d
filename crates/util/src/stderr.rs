//! Standard error that never panics. `eprintln!` panics when stderr is closed or full
//! (`hangar run 2>&1 | head -1`: exit 101 after the first job, the run stopped). A
//! diagnostic that cannot be written is dropped: the work it describes goes on, and the
//! exit code is the work's. [`errln!`] is the only way Hangar's own code writes to stderr.

use std::io::Write;

/// Writes to stderr, dropping the message when that fails.
/// Control characters are escaped ([`crate::text::terminal_safe`]) and URL passwords
/// masked ([`crate::text::redact_credentials`]): messages quote names, values and errors
/// from files and remotes.
pub fn write_fmt(args: std::fmt::Arguments<'_>) {
    let text = match args.as_str() {
        Some(s) => std::borrow::Cow::Borrowed(s),
        None => std::borrow::Cow::Owned(args.to_string()),
    };
    let text = crate::text::redact_credentials(&text);
    let _ = std::io::stderr().lock().write_all(crate::text::terminal_safe(&text).as_bytes());
}

/// `eprintln!` that never panics (see the module doc).
#[macro_export]
macro_rules! errln {
    () => {
        $crate::stderr::write_fmt(format_args!("\n"))
    };
    ($($arg:tt)*) => {
        $crate::stderr::write_fmt(format_args!("{}\n", format_args!($($arg)*)))
    };
}

/// `eprint!` that never panics (see the module doc).
#[macro_export]
macro_rules! err {
    ($($arg:tt)*) => {
        $crate::stderr::write_fmt(format_args!($($arg)*))
    };
}
