//! The `thermoflow` command line.
use std::process::ExitCode;

mod cli;

fn main() -> ExitCode {
    // With SIGXFSZ handled, a write past a file-size limit (ulimit -f) fails with EFBIG and is
    // reported as any other failed write (one line naming the file), instead of the signal
    // ending the process.
    #[cfg(unix)]
    let _ = signal_hook::flag::register(signal_hook::consts::SIGXFSZ, std::sync::Arc::default());
    match cli::main() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(cli::exit_code(&e))
        }
    }
}
