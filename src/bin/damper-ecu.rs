//! damper-ecu: the semi-active suspension controller daemon.
//!
//! Exit codes: 0 stopped on SIGTERM/SIGINT (fail-safe sent) or config valid
//! with --check-config; 2 invalid configuration (also an interface name the
//! kernel refuses when opened); 1 any other failure (after fail-safe was
//! sent), or an answer of --check-config that cannot be written. A panic on any thread sends fail-safe from the panic
//! hook and aborts (SIGABRT), which systemd restarts.
#![deny(unsafe_code)] // as the library: no unsafe outside its named blocks

use clap::Parser;
#[cfg(feature = "man")]
#[path = "common/man.rs"]
mod man;
#[path = "common/refusal.rs"]
mod refusal;
use damper_ecu::files::check::ConfigCheck;
use damper_ecu::files::config::LoadedConfig;
use damper_ecu::shell::can::SocketCanOpener;
use damper_ecu::shell::ecu::{
    default_config_path, forward_signals, install_fail_safe_on_panic, run_ecu,
};
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    version,
    about = "Semi-active MR damper controller on SocketCAN (static output feedback, eq. 12-13)"
)]
struct Args {
    /// Configuration file.
    #[arg(long, default_value_os_t = default_config_path())]
    config: PathBuf,
    /// Validate the configuration (and the DBC, vehicle and gain it names),
    /// print the bus budget of its [bus] table, then exit: 0 valid, 2 not.
    #[arg(long)]
    check_config: bool,
    /// With --check-config: the bus budget as JSON on stdout (also when refused).
    #[arg(long, requires = "check_config")]
    json: bool,
    /// When the daemon stops on SIGTERM or SIGINT: write the run's counters
    /// (per corner, and the loop's: reopens, reloads, missed deadlines,
    /// unknown frames, bus errors) to FILE as one JSON document.
    #[arg(long, value_name = "FILE", conflicts_with = "check_config")]
    counters_json: Option<PathBuf>,
}

/// Writes a line to stderr, ignoring failure: a log reader that went away
/// (a closed pipe) must never take the controller down with it.
fn say(line: std::fmt::Arguments) {
    let _ = writeln!(std::io::stderr(), "{line}");
}

/// A log sink for tracing that drops what it cannot write.
struct Stderr;

impl Write for Stderr {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let _ = std::io::stderr().write_all(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        let _ = std::io::stderr().flush();
        Ok(())
    }
}

fn main() -> ExitCode {
    #[cfg(feature = "man")]
    if let Some(dir) = man::requested() {
        return generate_man(&dir);
    }
    // A refused command line with --json: the shape of --check-config's refusal.
    let args: Args =
        refusal::parse(serde_json::json!({"valid": false, "warnings": [], "bus": null}));
    if args.check_config {
        return check_config(&args);
    }
    // One thread: the loop is I/O bound and a single thread keeps the
    // latency free of cross-thread wake-ups.
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            say(format_args!("damper-ecu: cannot start the runtime: {e}"));
            return ExitCode::from(1);
        }
    };
    // Signal handlers first: a SIGHUP or SIGTERM while the configuration is
    // read waits for the loop instead of killing the process.
    let requests = match runtime.block_on(async { forward_signals() }) {
        Ok(r) => r,
        Err(e) => {
            say(format_args!("damper-ecu: installing signal handlers: {e}"));
            return ExitCode::from(1);
        }
    };
    let config = match LoadedConfig::load_for_service(&args.config) {
        Ok(c) => c,
        Err(e) => {
            say(format_args!("damper-ecu: invalid configuration: {e}"));
            return ExitCode::from(2);
        }
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(config.file.log_level.get_ref()));
    // Colour only on a terminal: the journal and log files get plain text.
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(ansi)
        .with_writer(|| Stderr)
        .init();
    // From here on a panic on any thread leaves fail-safe on the bus.
    install_fail_safe_on_panic();
    for w in &config.warnings {
        tracing::warn!("{w}");
    }
    if config.secoc.is_some() {
        // The keys are in memory from here on: no core dump may hold them.
        damper_ecu::shell::freshness::keep_keys_out_of_core_dumps();
    }
    // Configured: memory locked, scheduling read; one log line either way.
    damper_ecu::shell::realtime::lock_memory().log();
    let result = runtime.block_on(run_ecu(config, SocketCanOpener, requests));
    // A reload still reading a file (a FIFO, a stalled network mount) must
    // not hold the exit: fail-safe is already on the bus.
    runtime.shutdown_timeout(std::time::Duration::from_millis(200));
    match result {
        Ok(summary) => match &args.counters_json {
            Some(path) => write_counters(path, &summary),
            None => ExitCode::SUCCESS,
        },
        Err(e) if e.is_configuration() => {
            say(format_args!("damper-ecu: invalid configuration: {e}"));
            ExitCode::from(2)
        }
        Err(e) => {
            say(format_args!("damper-ecu: {e:#}"));
            ExitCode::from(1)
        }
    }
}

/// `--counters-json FILE`: the run's counters, once the loop has stopped
/// (fail-safe is on the bus by then); a file that cannot be written is a
/// failure (exit 1).
fn write_counters(
    path: &std::path::Path,
    summary: &damper_ecu::shell::ecu::RunSummary,
) -> ExitCode {
    let mut text = match serde_json::to_string_pretty(summary) {
        Ok(t) => t,
        Err(e) => {
            say(format_args!("damper-ecu: the counters as JSON: {e}"));
            return ExitCode::from(1);
        }
    };
    text.push('\n');
    match std::fs::write(path, text) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            say(format_args!(
                "damper-ecu: cannot write the counters to {}: {e}",
                path.display()
            ));
            ExitCode::from(1)
        }
    }
}

/// `--check-config`: everything start-up checks, and the bus budget printed
/// whether or not it fits (exit 2 when anything, the budget included, fails;
/// 1 when the answer cannot be written). With `--json`, stdout is one JSON
/// document, warnings included; every human line goes to stderr.
fn check_config(args: &Args) -> ExitCode {
    let (code, stdout) = check_config_report(args);
    let mut out = std::io::stdout().lock();
    if let Err(e) = out.write_all(stdout.as_bytes()).and_then(|()| out.flush()) {
        say(format_args!("damper-ecu: cannot write the answer: {e}"));
        return ExitCode::from(1);
    }
    ExitCode::from(code)
}

/// The exit code and what goes to stdout; human lines meant for stderr are
/// written there as they come.
fn check_config_report(args: &Args) -> (u8, String) {
    let check = ConfigCheck::of(&args.config);
    // A file that did not load has no warnings: warnings, then the refusal.
    for w in &check.warnings {
        say(format_args!("damper-ecu: warning: {w}"));
    }
    if let Some(e) = &check.error {
        say(format_args!("damper-ecu: invalid configuration: {e}"));
    }
    if args.json {
        if let Some(summary) = check.summary() {
            say(format_args!("{summary}"));
        }
        let json = serde_json::to_value(&check).map_or_else(
            |e| format!("{{\"valid\": false, \"error\": \"cannot write the report: {e}\"}}"),
            |v| v.to_string(),
        );
        return (check.exit_code(), format!("{json}\n"));
    }
    (check.exit_code(), check.stdout_text())
}

/// The man page damper-ecu(8) with the daemon's EXIT STATUS, SIGNALS and
/// FILES sections, and the completions (`--generate-man DIR`, feature `man`).
#[cfg(feature = "man")]
fn generate_man(dir: &std::path::Path) -> ExitCode {
    use clap::CommandFactory;
    let mut extra = man::exit_status(&[
        ("0", "Stopped on SIGTERM or SIGINT (fail-safe current sent first), or the configuration is valid with \\fB\\-\\-check\\-config\\fR."),
        ("1", "Any other failure (after fail-safe was sent), or the answer of \\fB\\-\\-check\\-config\\fR cannot be written."),
        ("2", "Invalid configuration: a file named by it, a value out of range, a bus schedule that does not fit, or an interface name the kernel refuses when it is opened."),
    ]);
    extra.push_str(
        ".SH SIGNALS\n\
.TP\n.B SIGHUP\n\
Reload: reads the configuration and the files it names again and applies them between two control periods; \
a configuration that does not load is refused with a log line and the running one is kept. \
Reloads are paced to one per status period: a burst of SIGHUPs is one reload.\n\
.TP\n.B SIGTERM, SIGINT\n\
Sends the fail-safe current on every corner, then exits with status 0.\n\
.PP\nA panic on any thread sends fail-safe from the panic hook and aborts (SIGABRT); systemd restarts the service.\n\
.SH FILES\n\
.TP\n.I /etc/damper\\-ecu/damper\\-ecu.toml\n\
The configuration the packaged service reads (its unit passes \\fB\\-\\-config\\fR; without the option the daemon reads config/damper\\-ecu.toml in its working directory): CAN interface, control period, corners, current limits, fail-safe current, log level, and the files below, named relative to its directory.\n\
.TP\n.I /etc/damper\\-ecu/damper\\-packed.dbc\n\
The DBC of the shipped packed layout (also damper.dbc, per corner, and damper\\-fd.dbc, CAN FD).\n\
.TP\n.I /etc/damper\\-ecu/vehicle.toml\n\
The vehicle and damper parameters.\n\
.TP\n.I /etc/damper\\-ecu/gain.toml\n\
The static output feedback gain K and its control period.\n\
.TP\n.I /usr/lib/systemd/system/damper\\-ecu.service\n\
The systemd unit (Type=notify, watchdog; systemctl reload sends SIGHUP).\n\
.SH \"SEE ALSO\"\n\\fBdamper\\-plant\\fR(1), \\fBdamper\\-probe\\fR(1), \\fBdamper\\-lab\\fR(1), \\fBsystemctl\\fR(1)\n",
    );
    match man::generate("damper-ecu", Args::command(), "8", &extra, dir) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            say(format_args!(
                "damper-ecu: writing the man pages into {}: {e}",
                dir.display()
            ));
            ExitCode::from(1)
        }
    }
}
