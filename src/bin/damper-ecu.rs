//! damper-ecu: the semi-active suspension controller daemon.
//!
//! Exit codes: 0 stopped on SIGTERM/SIGINT (fail-safe sent) or config valid
//! with --check-config; 2 invalid configuration; 1 any other failure (after
//! fail-safe was sent). A panic on any thread sends fail-safe from the panic
//! hook and aborts (SIGABRT), which systemd restarts.
#![deny(unsafe_code)] // as the library: no unsafe outside its named blocks

use anyhow::Context;
use clap::Parser;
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
    let args = Args::parse();
    if args.check_config {
        return check_config(&args);
    }
    let config = match LoadedConfig::load(&args.config) {
        Ok(c) => c,
        Err(e) => {
            say(format_args!("damper-ecu: invalid configuration: {e}"));
            return ExitCode::from(2);
        }
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(&config.file.log_level));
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
    // Configured: memory locked, scheduling read; one log line either way.
    damper_ecu::shell::realtime::lock_memory().log();
    match run(config) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            say(format_args!("damper-ecu: {e:#}"));
            ExitCode::from(1)
        }
    }
}

fn run(config: LoadedConfig) -> anyhow::Result<()> {
    // One thread: the loop is I/O bound and a single thread keeps the
    // latency free of cross-thread wake-ups.
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let requests = forward_signals().context("installing signal handlers")?;
        run_ecu(config, SocketCanOpener, requests).await?;
        Ok(())
    })
}

/// `--check-config`: everything start-up checks, and the bus budget printed
/// whether or not it fits (exit 2 when anything, the budget included, fails).
fn check_config(args: &Args) -> ExitCode {
    let mut out = std::io::stdout();
    let config = match LoadedConfig::load_without_bus_check(&args.config) {
        Ok(c) => c,
        Err(e) => {
            say(format_args!("damper-ecu: invalid configuration: {e}"));
            if args.json {
                let _ = writeln!(
                    out,
                    "{}",
                    serde_json::json!({"valid": false, "error": e.to_string(), "bus": null})
                );
            }
            return ExitCode::from(2);
        }
    };
    for w in &config.warnings {
        say(format_args!("damper-ecu: warning: {w}"));
    }
    let fits = config.bus.as_ref().is_none_or(|b| b.fits());
    if args.json {
        let _ = writeln!(
            out,
            "{}",
            serde_json::json!({"valid": fits, "bus": config.bus, "corners": config.settings.corners.len(), "interface": config.file.interface})
        );
    } else {
        match &config.bus {
            Some(bus) => {
                let kind = match bus.data_bitrate {
                    Some(d) => format!(
                        "CAN FD, data phase {d} bit/s (frames over 8 bytes with bit-rate switch)"
                    ),
                    None => "Classical CAN".to_string(),
                };
                let _ = writeln!(
                    out,
                    "bus budget: {} bit/s {kind}, worst-case stuffing, max_load {:.0} %",
                    bus.bitrate,
                    100.0 * bus.max_load
                );
                let _ = writeln!(
                    out,
                    "  {:<16} {:>10} {:>6} {:>9} {:>9}",
                    "message", "frames/s", "bits", "time", "load"
                );
                for m in &bus.messages {
                    let _ = writeln!(
                        out,
                        "  {:<16} {:>10.1} {:>6} {:>6.1} µs {:>8.2} %",
                        m.name,
                        m.frames_per_s,
                        m.bits,
                        m.tx_time_us,
                        100.0 * m.load
                    );
                }
                let _ = writeln!(
                    out,
                    "  {:<16} {:>10} {:>6} {:>9} {:>8.2} %",
                    "total",
                    "",
                    "",
                    "",
                    100.0 * bus.load
                );
                if let Some(p) = bus.shortest_period_ms {
                    let _ = writeln!(
                        out,
                        "  shortest period that fits at this bit rate: {p:.3} ms"
                    );
                }
                match (bus.bitrate_needed, bus.data_bitrate_needed) {
                    (Some(b), Some(d)) => {
                        let _ = writeln!(out, "  bit rates this period needs (same data/nominal ratio): {b:.0} / {d:.0} bit/s");
                    }
                    (Some(b), None) => {
                        let _ = writeln!(out, "  bit rate this period needs: {b:.0} bit/s");
                    }
                    _ => {}
                }
            }
            None => say(format_args!(
                "damper-ecu: warning: no [bus] table: the schedule's bus load is not checked"
            )),
        }
    }
    if !fits {
        let reason = config.bus.as_ref().map(|b| b.refusal()).unwrap_or_default();
        say(format_args!(
            "damper-ecu: invalid configuration: {}: bus.max_load: {reason}",
            args.config.display()
        ));
        return ExitCode::from(2);
    }
    let k = config.gain.k;
    let _ = writeln!(
        out,
        "{}: ok ({} corner(s) on {}, K = [{}, {}], current {}..{} A, fail-safe {} A)",
        args.config.display(),
        config.settings.corners.len(),
        config.file.interface,
        k[0],
        k[1],
        config.settings.min_current_a,
        config.settings.max_current_a,
        config.settings.fail_safe_current_a
    );
    ExitCode::SUCCESS
}
