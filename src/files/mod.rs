//! Files the tools and the daemon read: the daemon config, the DBC, the
//! vehicle and gain files. Each parser validates as a whole and fails with
//! the file, the line, the key and the reason ([`error::FileError`]).

pub mod check;
pub mod config;
pub mod dbc;
pub mod error;
pub mod freshness;
pub mod gain;
pub mod key;
pub mod secoc;
pub mod vehicle;

use std::io::{Read, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::Path;

/// Largest configuration, vehicle, gain or vertices file read (1 MiB): far
/// above any real one, and a bound that `/dev/zero` or a wrong path to a
/// disk image meets at once instead of exhausting memory.
pub const MAX_CONFIG_FILE_BYTES: u64 = 1 << 20;
/// Largest DBC read (16 MiB: a whole vehicle's DBC is a few MB).
pub const MAX_DBC_FILE_BYTES: u64 = 16 << 20;
/// Largest data file read (rig data, road profiles: 256 MiB).
pub const MAX_DATA_FILE_BYTES: u64 = 256 << 20;

/// Reads at most `limit` bytes of `path`; a longer file is an error, not a
/// truncated read. The one way the project reads a file it parses.
///
/// A file whose size or modification time changes while it is read is an
/// error too: a writer is still at it, and what was read may be any prefix
/// of the file it will be (a config cut before its last corner, say). The
/// way to replace a file that the daemon may read at any moment is to write
/// the new one beside it and rename it into place.
pub fn read_bounded(path: &Path, limit: u64) -> std::io::Result<Vec<u8>> {
    let mut file = std::fs::File::open(path)?;
    let before = file.metadata()?;
    let mut bytes = Vec::new();
    (&mut file).take(limit + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > limit {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("larger than {limit} bytes: not a file of this kind"),
        ));
    }
    let after = file.metadata()?;
    if before.is_file() && !unchanged(&before, &after, bytes.len()) {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            "changed while it was read (a write in progress): write the new file beside it and rename it into place",
        ));
    }
    Ok(bytes)
}

/// Whether a regular file read as `read` bytes stayed as it was.
fn unchanged(before: &std::fs::Metadata, after: &std::fs::Metadata, read: usize) -> bool {
    before.len() == after.len()
        && after.len() == read as u64
        && before.modified().ok() == after.modified().ok()
}

/// [`read_bounded`] as UTF-8 text.
pub fn read_bounded_text(path: &Path, limit: u64) -> std::io::Result<String> {
    String::from_utf8(read_bounded(path, limit)?).map_err(|e| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("not UTF-8 text (byte {})", e.utf8_error().valid_up_to()),
        )
    })
}

/// Longest line of a data file (rig CSV, road profile): a row is a few
/// numbers, well under 1 KiB.
pub const MAX_DATA_LINE_BYTES: usize = 64 << 10;

/// [`read_bounded_text`] for line-oriented data files that may be large:
/// also a line longer than `max_line` bytes is an error, found as the file
/// is read, so `/dev/zero` or a binary file given by mistake is refused
/// after `max_line` bytes instead of after `limit` bytes in memory.
pub fn read_bounded_lines(path: &Path, limit: u64, max_line: usize) -> std::io::Result<String> {
    let bytes = read_bounded_lines_from(std::fs::File::open(path)?, limit, max_line)?;
    String::from_utf8(bytes).map_err(|e| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("not UTF-8 text (byte {})", e.utf8_error().valid_up_to()),
        )
    })
}

/// The bytes of [`read_bounded_lines`] from any reader (a file, standard
/// input): at most `limit` bytes, no line longer than `max_line`.
pub fn read_bounded_lines_from(
    mut reader: impl Read,
    limit: u64,
    max_line: usize,
) -> std::io::Result<Vec<u8>> {
    let mut bytes = Vec::new();
    let mut chunk = vec![0u8; 64 << 10];
    // Where the current (unfinished) line starts in `bytes`.
    let mut line_start = 0;
    loop {
        let n = match reader.read(&mut chunk) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        };
        let offset = bytes.len();
        bytes.extend_from_slice(&chunk[..n]);
        if let Some(last) = chunk[..n].iter().rposition(|&b| b == b'\n') {
            line_start = offset + last + 1;
        }
        if bytes.len() - line_start > max_line {
            let line = bytes[..line_start].iter().filter(|&&b| b == b'\n').count() + 1;
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("line {line} is longer than {max_line} bytes: not a file of this kind"),
            ));
        }
        if bytes.len() as u64 > limit {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("larger than {limit} bytes: not a file of this kind"),
            ));
        }
    }
    Ok(bytes)
}

/// Writes `bytes` to `path` through a temporary file beside it, created
/// with `mode`: written, flushed to disk, renamed into place, and the
/// directory flushed. A reader (the daemon on a reload, a tool) sees the old
/// file or the new one, never a half-written one, and a crash leaves one of
/// them on disk. The one way the project writes a file something else reads.
pub fn write_atomically(path: &Path, bytes: &[u8], mode: u32) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let name = path
        .file_name()
        .ok_or_else(|| std::io::Error::new(std::io::ErrorKind::InvalidInput, "no file name"))?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".tmp.{}", std::process::id()));
    let tmp = dir.join(tmp_name);
    let result = (|| {
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .mode(mode)
            .open(&tmp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
        drop(file);
        std::fs::rename(&tmp, path)?;
        std::fs::File::open(dir)?.sync_all()
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_that_changes_while_read_is_told_apart() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ecu.toml");
        std::fs::write(&path, "a = 1\n").unwrap();
        let before = std::fs::metadata(&path).unwrap();
        assert!(unchanged(&before, &before, 6));
        // Bytes appended by a writer still at it: another length.
        std::fs::write(&path, "a = 1\nb = 2\n").unwrap();
        let after = std::fs::metadata(&path).unwrap();
        assert!(!unchanged(&before, &after, 6));
        // Fewer bytes read than the file has.
        assert!(!unchanged(&after, &after, 6));
        assert_eq!(read_bounded_text(&path, 1024).unwrap(), "a = 1\nb = 2\n");
    }
}
