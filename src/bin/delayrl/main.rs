//! The `delayrl` command line: a thin layer over the library. `args` declares the flags,
//! `commands` runs each command; this file sets the process up and maps errors to exit
//! codes.

mod args;
mod commands;

use std::process::ExitCode;

use clap::Parser;

use args::Cli;

fn main() -> ExitCode {
    // Die quietly when stdout is closed early (`delayrl demo | head`), as Unix tools do,
    // instead of panicking on the broken pipe.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of a signal before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    // Keep freed tensor buffers in the heap instead of returning each to the kernel: candle
    // allocates megabyte buffers per op, and re-faulting their pages cost the Nature-CNN
    // update 160 ms instead of 115 ms (measured with bench-atari's update loop).
    #[cfg(target_os = "linux")]
    // SAFETY: mallopt only changes allocator thresholds; nothing has been allocated yet.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 30);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // Small networks are fastest on one thread. SAFETY: no other thread exists yet.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if !e.use_stderr() => {
            // --help and --version.
            print!("{e}");
            return ExitCode::SUCCESS;
        }
        Err(e) if e.kind() == clap::error::ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
            eprint!("{}", e.render());
            return ExitCode::from(2);
        }
        Err(e) => {
            let text = e.render().to_string();
            let line = text.lines().find(|l| !l.trim().is_empty()).unwrap_or("error: bad arguments");
            eprintln!("{line}");
            return ExitCode::from(2);
        }
    };
    match commands::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", format!("{e:#}").replace('\n', " "));
            ExitCode::from(exit_code(&e))
        }
    }
}

/// 2 for usage and config errors, 1 for failures at run time (see `Error::exit_code`);
/// errors of the command line itself (a flag that does not fit) are usage errors.
fn exit_code(e: &anyhow::Error) -> u8 {
    if let Some(e) = e.downcast_ref::<delayrl::error::Error>() {
        return e.exit_code();
    }
    if e.downcast_ref::<delayrl::env::EnvError>().is_some() {
        return 2;
    }
    if e.downcast_ref::<std::io::Error>().is_some() {
        return 1;
    }
    2
}
