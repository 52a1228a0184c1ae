//! `--json` on a refusal: the error as one JSON document on stdout
//! (`{"error": ..., "exit": ...}` and the binary's own fields), besides the
//! human line on stderr, so a script that parses stdout sees why.

use std::io::Write;

/// Whether the command line asks for JSON (before clap has parsed it, so a
/// refused command line is answered in JSON too).
pub fn wants_json() -> bool {
    std::env::args_os().skip(1).any(|a| a == "--json")
}

/// Prints `{"error": error, "exit": exit}`, merged with the object `extra`,
/// as one line on stdout; a stdout that went away is ignored (the stderr
/// line and the exit status still tell).
pub fn print_error(error: &str, exit: u8, extra: serde_json::Value) {
    let mut doc = serde_json::json!({"error": error, "exit": exit});
    if let (Some(doc), serde_json::Value::Object(extra)) = (doc.as_object_mut(), extra) {
        for (k, v) in extra {
            doc.entry(k).or_insert(v);
        }
    }
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{doc}").and_then(|()| out.flush());
}

/// `P::parse()`, except that with `--json` a refused command line (exit 2)
/// also prints its error as JSON on stdout. Help and version are printed as
/// clap prints them.
pub fn parse<P: clap::Parser>(extra: serde_json::Value) -> P {
    match P::try_parse() {
        Ok(p) => p,
        Err(e) => {
            use clap::error::ErrorKind;
            let shown = matches!(
                e.kind(),
                ErrorKind::DisplayHelp
                    | ErrorKind::DisplayVersion
                    | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
            );
            if !shown && wants_json() {
                let text = e.render().to_string();
                let first = text.lines().next().unwrap_or_default();
                let message = first.strip_prefix("error: ").unwrap_or(first);
                print_error(message, 2, extra);
            }
            e.exit()
        }
    }
}
