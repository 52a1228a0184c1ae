//! The hidden `--generate-man DIR` of every binary (feature `man`): the man
//! page of the binary and one per subcommand (roff, from the clap
//! definitions) and its bash, zsh and fish completions, written into DIR.
//! The lean daemon build has no feature `man`: the flag and these crates
//! are absent there.

use clap_complete::Shell;
use std::path::{Path, PathBuf};

/// The flag, checked before clap parses (so a binary with required
/// arguments or a required subcommand still writes its pages).
pub const FLAG: &str = "--generate-man";

/// `Some(DIR)` when the command line is `BIN --generate-man DIR`.
pub fn requested() -> Option<PathBuf> {
    let mut args = std::env::args_os().skip(1);
    match (args.next(), args.next(), args.next()) {
        (Some(flag), Some(dir), None) if flag == FLAG => Some(PathBuf::from(dir)),
        _ => None,
    }
}

/// Writes (NAME: the binary's name) `NAME.SECTION` (with `extra`, raw roff sections appended), one
/// `NAME-SUB.SECTION` per subcommand, and the completions into `dir`;
/// prints each path written on stderr.
pub fn generate(
    name: &'static str,
    cmd: clap::Command,
    section: &str,
    extra: &str,
    dir: &Path,
) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    // The derive names every binary after the package: the page is the binary's.
    let mut cmd = cmd.name(name).bin_name(name);
    cmd.build();
    let mut page = Vec::new();
    clap_mangen::Man::new(cmd.clone())
        .section(section)
        .render(&mut page)?;
    page.extend_from_slice(extra.as_bytes());
    write(&dir.join(format!("{name}.{section}")), &page)?;
    for sub in cmd.get_subcommands().filter(|s| s.get_name() != "help") {
        // The page's name; leaked, as clap names are 'static (one-shot tool).
        let sub_name: &'static str =
            Box::leak(format!("{name}-{}", sub.get_name()).into_boxed_str());
        let mut page = Vec::new();
        clap_mangen::Man::new(sub.clone().name(sub_name))
            .section(section)
            .render(&mut page)?;
        page.extend_from_slice(extra.as_bytes());
        write(&dir.join(format!("{sub_name}.{section}")), &page)?;
    }
    for shell in [Shell::Bash, Shell::Zsh, Shell::Fish] {
        let path = clap_complete::generate_to(shell, &mut cmd, name, dir)?;
        eprintln!("{}", path.display());
    }
    Ok(())
}

fn write(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    std::fs::write(path, bytes)?;
    eprintln!("{}", path.display());
    Ok(())
}

/// An EXIT STATUS section in roff from `(code, meaning)` pairs.
pub fn exit_status(codes: &[(&str, &str)]) -> String {
    let mut s = String::from(".SH \"EXIT STATUS\"\n");
    for (code, meaning) in codes {
        s.push_str(&format!(".TP\n.B {code}\n{meaning}\n"));
    }
    s
}
