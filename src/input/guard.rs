//! Third-party decoders that may panic on a malformed file (the fuzzing of `tests/fuzz.rs`
//! found such panics in the Parquet reader): run under [`guarded`], a panic becomes an input
//! error naming the file, and its text stays off the terminal.
use crate::error::{Error, Result};
use std::cell::Cell;
use std::path::Path;

thread_local! {
    /// Set while this thread runs a guarded decoder: its panic is reported as an error.
    static GUARDED: Cell<bool> = const { Cell::new(false) };
}

/// Runs `decode` on `path`; a panic inside it is the error "`what` failed on this file (…)".
pub fn guarded<T>(path: &Path, what: &str, decode: impl FnOnce() -> Result<T>) -> Result<T> {
    install_quiet_hook();
    let was = GUARDED.with(|g| g.replace(true));
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(decode));
    GUARDED.with(|g| g.set(was));
    outcome.unwrap_or_else(|payload| {
        let message = payload
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| payload.downcast_ref::<&str>().copied())
            .unwrap_or("no message");
        Err(Error::input(path, format!("{what} failed on this file ({message})")))
    })
}

/// Wraps the panic hook once: quiet on a guarded thread, the hook before it elsewhere.
fn install_quiet_hook() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !GUARDED.with(Cell::get) {
                previous(info);
            }
        }));
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_is_an_error_naming_the_file() {
        let p = Path::new("scan/lidar.parquet");
        let e = guarded::<()>(p, "the Parquet reader", || panic!("column start and length should not be negative")).unwrap_err();
        assert_eq!(
            e.to_string(),
            "scan/lidar.parquet: the Parquet reader failed on this file (column start and length should not be negative)"
        );
        assert_eq!(guarded(p, "x", || Ok(3)).unwrap(), 3);
        // The flag is down again: a later panic elsewhere is the ordinary kind.
        assert!(!GUARDED.with(Cell::get));
    }
}
