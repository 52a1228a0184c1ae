//! The key file of authenticated frames: AES-128 keys as hexadecimal text,
//! read once at start and again on reload, from a file only the service can
//! read (systemd `LoadCredential=`, [`credential_path`]).
//!
//! # Format
//!
//! UTF-8 text, one key per line; blank lines and lines starting with `#` are
//! ignored. A line is either `NAME HEX` (a named key; names are letters,
//! digits, `_`, `-` and `.`, each at most once) or `HEX` alone, which must
//! then be the file's only key and is named `default`. `HEX` is 32
//! hexadecimal digits (128 bits), upper or lower case.
//!
//! ```text
//! # damper-ecu keys (mode 0400, owner damper-ecu)
//! lvdt    000102030405060708090a0b0c0d0e0f
//! command 101112131415161718191a1b1c1d1e1f
//! ```
//!
//! The file must be a regular file with no permission bits for group or
//! other (`chmod 0400` or `0600`); a file readable by others is refused, as
//! ssh refuses a private key. The key bytes live in [`zeroize::Zeroizing`]
//! buffers (wiped when dropped), the text is read into one too, and neither
//! [`Key128`] nor [`KeyRing`] prints key material (`Debug` prints
//! `<redacted>`); an error names the file, the line and what is wrong, never
//! the text of the line.

use crate::core::secoc::KEY_BYTES;
use crate::files::error::{FileError, FileErrorKind};
use std::ffi::OsString;
use std::fmt;
use std::io::Read;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use zeroize::Zeroizing;

/// Largest key file read (64 KiB: thousands of keys).
pub const MAX_KEY_FILE_BYTES: u64 = 64 << 10;

/// The name of a key written without a name.
pub const DEFAULT_KEY_NAME: &str = "default";

/// One AES-128 key, wiped when dropped, never printed.
#[derive(Clone)]
pub struct Key128(Zeroizing<[u8; KEY_BYTES]>);

impl Key128 {
    /// A key from its bytes (the caller wipes its own copy).
    pub fn from_bytes(bytes: [u8; KEY_BYTES]) -> Self {
        Key128(Zeroizing::new(bytes))
    }

    /// The key bytes, for keying a MAC ([`crate::core::secoc`]).
    pub fn bytes(&self) -> &[u8; KEY_BYTES] {
        &self.0
    }
}

impl fmt::Debug for Key128 {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("Key128(<redacted>)")
    }
}

impl PartialEq for Key128 {
    /// Constant time: keys are compared when a reload tells a rotation.
    fn eq(&self, other: &Self) -> bool {
        self.0
            .iter()
            .zip(other.0.iter())
            .fold(0u8, |acc, (a, b)| acc | (a ^ b))
            == 0
    }
}

/// The keys of a key file, by name, in file order.
#[derive(Clone, PartialEq)]
pub struct KeyRing {
    keys: Vec<(String, Key128)>,
}

impl KeyRing {
    /// The key named `name`.
    pub fn get(&self, name: &str) -> Option<&Key128> {
        self.keys.iter().find(|(n, _)| n == name).map(|(_, k)| k)
    }

    /// The names, in file order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.keys.iter().map(|(n, _)| n.as_str())
    }

    /// How many keys.
    pub fn len(&self) -> usize {
        self.keys.len()
    }

    /// Whether there are none (never, for a loaded ring).
    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    /// The key named `name`, or an error naming the file and the names it
    /// has.
    pub fn require(&self, path: &Path, name: &str) -> Result<&Key128, FileError> {
        self.get(name).ok_or_else(|| {
            let names: Vec<&str> = self.names().collect();
            FileError::new(
                path,
                None,
                Some(name),
                format!("no key of this name (the file has: {})", names.join(", ")),
            )
            .with_kind(FileErrorKind::Missing)
        })
    }

    /// Reads and checks a key file (see the module documentation).
    pub fn load(path: &Path) -> Result<KeyRing, FileError> {
        let text = read_private(path)?;
        let text = std::str::from_utf8(&text).map_err(|e| {
            FileError::new(
                path,
                None,
                None,
                format!("not UTF-8 text (byte {})", e.valid_up_to()),
            )
            .with_kind(FileErrorKind::Io)
        })?;
        Self::parse(path, text)
    }

    /// Parses the text of a key file; `path` names it in errors.
    pub fn parse(path: &Path, text: &str) -> Result<KeyRing, FileError> {
        let mut keys: Vec<(String, Key128)> = Vec::new();
        let mut unnamed_line = None;
        for (index, raw) in text.lines().enumerate() {
            let line = index + 1;
            let content = raw.trim();
            if content.is_empty() || content.starts_with('#') {
                continue;
            }
            let fields: Vec<&str> = content.split_whitespace().collect();
            let (name, hex) = match fields.as_slice() {
                [hex] => {
                    unnamed_line = Some(line);
                    (DEFAULT_KEY_NAME, *hex)
                }
                [name, hex] => (*name, *hex),
                _ => {
                    return Err(FileError::new(
                        path,
                        Some(line),
                        None,
                        format!(
                            "{} fields: a line is `NAME HEX` or a single `HEX`",
                            fields.len()
                        ),
                    )
                    .with_kind(FileErrorKind::Syntax))
                }
            };
            if !name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
            {
                return Err(FileError::new(
                    path,
                    Some(line),
                    None,
                    "a key name is letters, digits, `_`, `-` and `.`",
                )
                .with_kind(FileErrorKind::Syntax));
            }
            let key = decode_hex(hex).map_err(|reason| {
                FileError::new(path, Some(line), Some(name), reason)
                    .with_kind(FileErrorKind::Syntax)
            })?;
            if keys.iter().any(|(n, _)| n == name) {
                return Err(FileError::new(
                    path,
                    Some(line),
                    Some(name),
                    "a second key of this name",
                ));
            }
            keys.push((name.to_string(), key));
        }
        if keys.is_empty() {
            return Err(FileError::new(path, None, None, "no key in the file")
                .with_kind(FileErrorKind::Missing));
        }
        if let Some(line) = unnamed_line.filter(|_| keys.len() > 1) {
            return Err(FileError::new(
                path,
                Some(line),
                None,
                "a key without a name must be the file's only key",
            ));
        }
        Ok(KeyRing { keys })
    }
}

impl fmt::Debug for KeyRing {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_map()
            .entries(self.keys.iter().map(|(n, _)| (n, "<redacted>")))
            .finish()
    }
}

/// 32 hexadecimal digits into a key; the reason never quotes the digits.
fn decode_hex(hex: &str) -> Result<Key128, String> {
    let digits = hex.as_bytes();
    if digits.len() != 2 * KEY_BYTES {
        return Err(format!(
            "{} characters: a 128-bit key is {} hexadecimal digits",
            digits.len(),
            2 * KEY_BYTES
        ));
    }
    let mut key = Zeroizing::new([0u8; KEY_BYTES]);
    for (i, pair) in digits.chunks(2).enumerate() {
        let nibble = |c: u8, at: usize| -> Result<u8, String> {
            (c as char)
                .to_digit(16)
                .map(|d| d as u8)
                .ok_or_else(|| format!("character {} is not a hexadecimal digit", at + 1))
        };
        key[i] = (nibble(pair[0], 2 * i)? << 4) | nibble(pair[1], 2 * i + 1)?;
    }
    Ok(Key128(key))
}

/// The bytes of a key file, after checking that only its owner can read it.
fn read_private(path: &Path) -> Result<Zeroizing<Vec<u8>>, FileError> {
    let mut file = std::fs::File::open(path).map_err(|e| FileError::io(path, &e))?;
    let meta = file.metadata().map_err(|e| FileError::io(path, &e))?;
    if !meta.is_file() {
        return Err(
            FileError::new(path, None, None, "not a regular file").with_kind(FileErrorKind::Io)
        );
    }
    let mode = meta.permissions().mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(FileError::new(
            path,
            None,
            None,
            format!(
                "permissions {mode:04o} are too open: a key file is for its owner only (chmod 0400)"
            ),
        )
        .with_kind(FileErrorKind::Io));
    }
    // Sized up front so that reading does not reallocate and leave copies of
    // the text behind.
    let mut bytes = Zeroizing::new(Vec::with_capacity(MAX_KEY_FILE_BYTES as usize + 1));
    (&mut file)
        .take(MAX_KEY_FILE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| FileError::io(path, &e))?;
    // One byte past the bound read tells a file too large (also one that
    // grew since it was opened).
    if bytes.len() as u64 > MAX_KEY_FILE_BYTES {
        return Err(FileError::new(
            path,
            None,
            None,
            format!("larger than {MAX_KEY_FILE_BYTES} bytes: not a key file"),
        )
        .with_kind(FileErrorKind::Io));
    }
    Ok(bytes)
}

/// The environment variable systemd sets for a unit with `LoadCredential=`.
pub const CREDENTIALS_DIRECTORY: &str = "CREDENTIALS_DIRECTORY";

/// The path of credential `name` under `$CREDENTIALS_DIRECTORY` (systemd
/// `LoadCredential=NAME:/etc/credstore/...` places it there, readable by
/// the service alone, mode 0400).
pub fn credential_path(name: &str) -> Result<PathBuf, FileError> {
    credential_path_in(std::env::var_os(CREDENTIALS_DIRECTORY), name)
}

/// [`credential_path`] with the variable's value given.
pub fn credential_path_in(directory: Option<OsString>, name: &str) -> Result<PathBuf, FileError> {
    let shown = Path::new(name);
    if name.is_empty() || name.contains('/') || name == "." || name == ".." {
        return Err(FileError::new(
            shown,
            None,
            None,
            "a credential name is a file name, without `/`",
        ));
    }
    match directory.filter(|d| !d.is_empty()) {
        Some(dir) => Ok(PathBuf::from(dir).join(name)),
        None => Err(FileError::new(
            shown,
            None,
            None,
            format!(
                "${CREDENTIALS_DIRECTORY} is not set: start the service with \
                 `LoadCredential={name}:/path/to/keyfile` or give the key file's path"
            ),
        )
        .with_kind(FileErrorKind::Missing)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    const HEX_A: &str = "000102030405060708090a0b0c0d0e0f";
    const HEX_B: &str = "101112131415161718191A1B1C1D1E1F";

    fn write(dir: &Path, name: &str, text: &str, mode: u32) -> PathBuf {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode)).unwrap();
        path
    }

    #[test]
    fn named_keys_and_a_single_unnamed_key() {
        let dir = tempfile::tempdir().unwrap();
        let text = format!("# keys\n\nlvdt {HEX_A}\n  command\t{HEX_B}  \n");
        let ring = KeyRing::load(&write(dir.path(), "k", &text, 0o400)).unwrap();
        assert_eq!(ring.names().collect::<Vec<_>>(), ["lvdt", "command"]);
        let a: [u8; 16] = std::array::from_fn(|i| i as u8);
        assert_eq!(ring.get("lvdt").unwrap().bytes(), &a);
        assert_eq!(ring.get("command").unwrap().bytes()[15], 0x1F);
        assert!(ring.get("status").is_none());
        let one = KeyRing::load(&write(dir.path(), "one", &format!("{HEX_A}\n"), 0o600)).unwrap();
        assert_eq!(
            one.require(Path::new("one"), DEFAULT_KEY_NAME)
                .unwrap()
                .bytes(),
            &a
        );
        let missing = ring.require(Path::new("k"), "status").unwrap_err();
        assert_eq!(missing.kind, FileErrorKind::Missing);
        assert!(missing.to_string().contains("lvdt, command"), "{missing}");
    }

    #[test]
    fn bad_files_are_refused_with_file_line_and_reason_and_no_key_text() {
        let dir = tempfile::tempdir().unwrap();
        let cases = [
            (format!("lvdt {}\n", &HEX_A[..30]), Some(1), "30 characters"),
            (format!("lvdt {HEX_A}00\n"), Some(1), "34 characters"),
            (
                format!("# x\nlvdt {}zz\n", &HEX_A[..30]),
                Some(2),
                "character 31 is not",
            ),
            (
                format!("lvdt {HEX_A}\nlvdt {HEX_B}\n"),
                Some(2),
                "a second key",
            ),
            (format!("{HEX_A}\ncommand {HEX_B}\n"), Some(1), "only key"),
            (format!("lvdt {HEX_A} extra\n"), Some(1), "3 fields"),
            (format!("lv/dt {HEX_A}\n"), Some(1), "a key name is"),
            ("# nothing\n".to_string(), None, "no key"),
        ];
        for (i, (text, line, reason)) in cases.iter().enumerate() {
            let path = write(dir.path(), &format!("k{i}"), text, 0o400);
            let err = KeyRing::load(&path).unwrap_err();
            assert_eq!(err.path, path);
            assert_eq!(err.line, *line, "{err}");
            assert!(err.reason.contains(reason), "{err}");
            let shown = err.to_string();
            assert!(
                !shown.contains(&HEX_A[..16]) && !shown.contains(&HEX_B[..16]),
                "{shown}"
            );
        }
    }

    #[test]
    fn a_missing_file_or_one_readable_by_others_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let missing = KeyRing::load(&dir.path().join("absent")).unwrap_err();
        assert_eq!(missing.kind, FileErrorKind::Io);
        assert!(missing.reason.contains("cannot read"), "{missing}");
        for mode in [0o640, 0o604, 0o644, 0o660] {
            let path = write(dir.path(), "open", &format!("{HEX_A}\n"), mode);
            let err = KeyRing::load(&path).unwrap_err();
            assert!(err.reason.contains("too open"), "{mode:o}: {err}");
        }
        let err = KeyRing::load(dir.path()).unwrap_err();
        assert!(err.reason.contains("regular file"), "{err}");
    }

    #[test]
    fn debug_prints_names_but_never_key_bytes() {
        let ring = KeyRing::parse(Path::new("k"), &format!("lvdt {HEX_A}\n")).unwrap();
        let text = format!("{ring:?} {:?}", ring.get("lvdt").unwrap());
        assert_eq!(text, r#"{"lvdt": "<redacted>"} Key128(<redacted>)"#);
    }

    #[test]
    fn a_rotated_key_compares_unequal() {
        let a = KeyRing::parse(Path::new("k"), &format!("lvdt {HEX_A}\n")).unwrap();
        let b = KeyRing::parse(Path::new("k"), &format!("lvdt {HEX_B}\n")).unwrap();
        assert_eq!(a, a.clone());
        assert_ne!(a, b);
    }

    #[test]
    fn credentials_directory_resolves_a_plain_name() {
        assert_eq!(
            credential_path_in(
                Some("/run/credentials/damper-ecu.service".into()),
                "damper-ecu.key"
            )
            .unwrap(),
            Path::new("/run/credentials/damper-ecu.service/damper-ecu.key")
        );
        let unset = credential_path_in(None, "damper-ecu.key").unwrap_err();
        assert!(
            unset.reason.contains("LoadCredential=damper-ecu.key:"),
            "{unset}"
        );
        assert!(credential_path_in(Some("/run/c".into()), "../etc/shadow").is_err());
        assert!(credential_path_in(Some("".into()), "k").is_err());
    }
}
