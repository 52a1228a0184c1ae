//! damper-probe: the measuring tool behind `scripts/bench-latency`.
//! `echo` answers LVDT frames with the same bytes on the command ids (the
//! raw baseline); `gateway-rule` prints the `cangw` rule of the kernel
//! gateway baseline; `latency` times LVDT → answer round trips one at a
//! time; `rate` measures the sustained round rate over several corners;
//! `paced` sends every corner's frame each period, as LVDTs do, and times
//! the answers. Frames are made through the same DBC and config the daemon
//! reads.
#![deny(unsafe_code)] // as the library: no unsafe outside its named blocks

use anyhow::Context;
use clap::{Parser, Subcommand};
use damper_ecu::files::config::LoadedConfig;
use damper_ecu::shell::probe;
use std::path::PathBuf;
#[cfg(feature = "man")]
#[path = "common/man.rs"]
mod man;
use std::time::Duration;

#[derive(Parser)]
#[command(
    version,
    about = "Bus latency probe and raw echo for scripts/bench-latency"
)]
struct Cli {
    /// The daemon's configuration (interface, DBC, corner messages).
    #[arg(long, default_value = "config/damper-ecu-per-corner.toml")]
    config: PathBuf,
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Answer each corner's LVDT frames on its command id, bytes unchanged.
    Echo {
        #[arg(long, default_value_t = 4)]
        corners: usize,
    },
    /// Time LVDT → setpoint round trips on the first corner.
    Latency {
        /// What answers: the raw echo (same bytes) or the daemon (a setpoint).
        #[arg(long, value_enum)]
        answer: AnswerKind,
        #[arg(long, default_value_t = 10_000)]
        frames: usize,
        #[arg(long, default_value_t = 1000)]
        timeout_ms: u64,
    },
    /// Print the `cangw` arguments of the kernel-gateway baseline for the
    /// first N corners, one rule per line.
    GatewayRule {
        #[arg(long, default_value_t = 1)]
        corners: usize,
    },
    /// One frame per corner every period, whatever the answers do; each
    /// answer timed from its frame's send.
    Paced {
        #[arg(long, value_enum)]
        answer: AnswerKind,
        #[arg(long, default_value_t = 4)]
        corners: usize,
        /// Frames per second per corner.
        #[arg(long, default_value_t = 1000.0)]
        rate_hz: f64,
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
        /// An answer later than this is lost.
        #[arg(long, default_value_t = 20)]
        timeout_ms: u64,
    },
    /// Time the daemon's core frame path (no I/O) natively: mean ns per
    /// LVDT frame through decode, checks, control and encode.
    FramePath {
        #[arg(long, default_value_t = 1_000_000)]
        frames: usize,
    },
    /// Sustained rounds of one frame per corner.
    Rate {
        #[arg(long, value_enum)]
        answer: AnswerKind,
        #[arg(long, default_value_t = 4)]
        corners: usize,
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
        #[arg(long, default_value_t = 1000)]
        timeout_ms: u64,
    },
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum AnswerKind {
    /// The same bytes on the command id (damper-probe echo).
    Echo,
    /// The bytes with the gateway rule's XOR (cangw, see gateway-rule).
    Gateway,
    /// A setpoint that is not fail-safe (damper-ecu, benches/python_peer.py).
    Setpoint,
}

impl From<AnswerKind> for probe::Answer {
    fn from(a: AnswerKind) -> Self {
        match a {
            AnswerKind::Echo => probe::Answer::Echo,
            AnswerKind::Gateway => probe::Answer::Gateway,
            AnswerKind::Setpoint => probe::Answer::Setpoint,
        }
    }
}

fn main() -> anyhow::Result<()> {
    #[cfg(feature = "man")]
    if let Some(dir) = man::requested() {
        use clap::CommandFactory;
        let extra = man::exit_status(&[
            ("0", "Success."),
            ("1", "Any failure (configuration, bus, timeout)."),
        ]);
        return man::generate("damper-probe", Cli::command(), "1", &extra, &dir)
            .with_context(|| format!("writing the man pages into {}", dir.display()));
    }
    let cli = Cli::parse();
    let config = LoadedConfig::load(&cli.config)?;
    let iface = config.file.interface.get_ref().clone();
    let corners: Vec<_> = config
        .settings
        .corners
        .iter()
        .map(|c| (c.lvdt, c.command))
        .collect();
    // The probe times one frame per corner and its own answer: a layout
    // whose corners share messages has no such pairs.
    for (i, (l, c)) in corners.iter().enumerate() {
        if corners[..i]
            .iter()
            .any(|(l2, c2)| l2.id == l.id || c2.id == c.id)
        {
            anyhow::bail!(
                "{}: corners share messages; the probe needs one LVDT and one command message per corner (config/damper-ecu-per-corner.toml)",
                cli.config.display()
            );
        }
    }
    if let Cmd::FramePath { frames } = cli.command {
        let ns = probe::frame_path_ns(&config.settings, frames);
        println!(
            "{}",
            serde_json::json!({ "frames": frames, "ns_per_frame": ns })
        );
        return Ok(());
    }
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async {
        match cli.command {
            Cmd::Echo { corners: n } => {
                let n = n.min(corners.len());
                let rx: Vec<u32> = corners[..n].iter().map(|(l, _)| l.id).collect();
                let tx: Vec<u32> = corners[..n].iter().map(|(_, c)| c.id).collect();
                eprintln!("damper-probe: echo running on {iface}");
                probe::echo(&iface, &rx, &tx, None).await.context("echo")?;
            }
            Cmd::Latency {
                answer,
                frames,
                timeout_ms,
            } => {
                let (lvdt, cmd) = corners.first().context("no corner configured")?;
                let f = probe::latency(
                    &iface,
                    lvdt,
                    cmd,
                    answer.into(),
                    frames,
                    Duration::from_millis(timeout_ms),
                )
                .await
                .context("latency probe")?;
                println!("{}", serde_json::to_string(&f)?);
            }
            Cmd::FramePath { .. } => unreachable!("handled before the runtime starts"),
            Cmd::GatewayRule { corners: n } => {
                for (lvdt, command) in &corners[..n.min(corners.len())] {
                    println!("{}", probe::gateway_rule(&iface, lvdt, command).join(" "));
                }
            }
            Cmd::Paced {
                answer,
                corners: n,
                rate_hz,
                seconds,
                timeout_ms,
            } => {
                anyhow::ensure!(
                    rate_hz > 0.0 && rate_hz <= 100_000.0,
                    "--rate-hz must be in (0, 100000]"
                );
                let f = probe::paced(
                    &iface,
                    &config.settings,
                    n.min(corners.len()),
                    answer.into(),
                    Duration::from_secs_f64(1.0 / rate_hz),
                    Duration::from_secs_f64(seconds),
                    Duration::from_millis(timeout_ms),
                )
                .await
                .context("paced probe")?;
                println!("{}", serde_json::to_string(&f)?);
            }
            Cmd::Rate {
                answer,
                corners: n,
                seconds,
                timeout_ms,
            } => {
                let n = n.min(corners.len());
                let f = probe::rate(
                    &iface,
                    &corners[..n],
                    answer.into(),
                    Duration::from_secs_f64(seconds),
                    Duration::from_millis(timeout_ms),
                )
                .await
                .context("rate probe")?;
                println!("{}", serde_json::to_string(&f)?);
            }
        }
        Ok(())
    })
}
