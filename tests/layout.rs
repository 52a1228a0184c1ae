//! The library's rooms depend one way (src/lib.rs, "# Layout"): `model` on
//! nothing of the crate, `core` on `model`, `files` on both; none of them on
//! the shell, the simulation or the offline tools. And the vehicle's core and
//! the physics read no clock and do no I/O. Checked on the sources, so a
//! stray `use` fails here rather than in a review.

use std::path::{Path, PathBuf};

fn sources(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            out.extend(sources(&path));
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
    out
}

/// The code of a file that ships: comments dropped, and everything from the
/// first `#[cfg(test)]` on (unit tests may use the shipped config files).
fn shipped_code(path: &Path) -> Vec<(usize, String)> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines()
        .enumerate()
        .take_while(|(_, l)| !l.trim_start().starts_with("#[cfg(test)]"))
        .filter(|(_, l)| !l.trim_start().starts_with("//"))
        .map(|(n, l)| (n + 1, l.to_string()))
        .collect()
}

fn violations(room: &str, forbidden: &[&str]) -> Vec<String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src").join(room);
    let mut found = Vec::new();
    for file in sources(&root) {
        for (line, code) in shipped_code(&file) {
            for f in forbidden {
                if code.contains(f) {
                    found.push(format!("{}:{line}: {f}: {}", file.display(), code.trim()));
                }
            }
        }
    }
    found
}

#[test]
fn dependencies_point_one_way() {
    let above =
        |rooms: &[&str]| -> Vec<String> { rooms.iter().map(|r| format!("crate::{r}")).collect() };
    for (room, forbidden) in [
        (
            "model",
            above(&["core", "files", "shell", "sim", "offline"]),
        ),
        ("core", above(&["files", "shell", "sim", "offline"])),
        ("files", above(&["shell", "sim", "offline"])),
    ] {
        let forbidden: Vec<&str> = forbidden.iter().map(String::as_str).collect();
        let found = violations(room, &forbidden);
        assert!(
            found.is_empty(),
            "src/{room} reaches up:\n{}",
            found.join("\n")
        );
    }
}

#[test]
fn the_core_and_the_physics_read_no_clock_and_do_no_io() {
    let io_and_clock = [
        "Instant::now",
        "SystemTime",
        "std::fs",
        "std::net",
        "tokio",
        "socketcan",
        "println!",
        "eprintln!",
        "std::thread",
    ];
    for room in ["core", "model"] {
        let found = violations(room, &io_and_clock);
        assert!(found.is_empty(), "src/{room}:\n{}", found.join("\n"));
    }
}
