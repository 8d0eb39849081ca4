//! MAVLink 2 signing key files: 32 secret bytes written as 64 hexadecimal characters on one
//! line, readable by their owner only. [`generate`] makes one (`formation keygen`), [`load`]
//! reads one and refuses a file that group or others can access or that does not hold
//! exactly one key.
//!
//! The bytes come from `/dev/urandom`, the kernel's CSPRNG read directly: the same source as
//! the `getrandom(2)` system call (identical since Linux 5.18, and on older kernels only
//! different before the pool is first seeded, during early boot, which is not when keys are
//! made), and no new dependency for the one read.

use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// Secret bytes of a MAVLink 2 signing key (the spec's `secret_key`).
pub const KEY_BYTES: usize = 32;

/// Permission bits that give group or others any access: a key file with one of them set is
/// refused, as ssh refuses a private key.
const SHARED_BITS: u32 = 0o077;

/// A MAVLink 2 signing key. Its `Debug` does not show the bytes.
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey([u8; KEY_BYTES]);

impl SigningKey {
    /// The key's bytes, as the signature's SHA-256 takes them.
    pub fn bytes(&self) -> &[u8; KEY_BYTES] {
        &self.0
    }

    /// A key from its bytes (tests and SETUP_SIGNING).
    pub fn from_bytes(bytes: [u8; KEY_BYTES]) -> SigningKey {
        SigningKey(bytes)
    }
}

impl std::fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SigningKey(..)")
    }
}

/// Why a key file could not be made or used.
#[derive(Debug, thiserror::Error)]
pub enum KeyFileError {
    /// `keygen` without `--force` on a file that exists.
    #[error("{path} exists: refusing to overwrite a key (give --force to replace it)")]
    Exists {
        /// The key file.
        path: PathBuf,
    },
    /// The file could not be read, written or inspected.
    #[error("key file {path}")]
    Io {
        /// The key file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// Group or others may access the file.
    #[error(
        "key file {path} has mode {mode:04o}: group or others can access it; make it readable by its owner only: chmod 600 {path}"
    )]
    Permissions {
        /// The key file.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// The file does not hold one key of 64 hexadecimal characters.
    #[error(
        "key file {path}: {found}; expected 64 hexadecimal characters on one line (formation keygen FILE makes one)"
    )]
    Format {
        /// The key file.
        path: PathBuf,
        /// What the file holds instead.
        found: String,
    },
    /// `/dev/urandom` could not be read.
    #[error("cannot read random bytes from /dev/urandom")]
    Random(#[source] std::io::Error),
}

/// Writes a new random key to `path` as one line of 64 hexadecimal characters, mode 0600.
/// An existing file is refused unless `force`; then it is replaced atomically (a new file
/// beside it, renamed over it), so the key never sits in a file of wider mode.
pub fn generate(path: &Path, force: bool) -> Result<(), KeyFileError> {
    let io = |source| KeyFileError::Io { path: path.to_owned(), source };
    if !force && path.symlink_metadata().is_ok() {
        return Err(KeyFileError::Exists { path: path.to_owned() });
    }
    let mut bytes = [0u8; KEY_BYTES];
    File::open("/dev/urandom").and_then(|mut f| f.read_exact(&mut bytes)).map_err(KeyFileError::Random)?;
    let line = hex(&bytes) + "\n";
    bytes.fill(0);
    let staging = if force { staging_path(path) } else { path.to_owned() };
    let written = write_private(&staging, line.as_bytes());
    if let Err(source) = written {
        if force {
            let _ = std::fs::remove_file(&staging);
        }
        return Err(match source.kind() {
            std::io::ErrorKind::AlreadyExists if !force => KeyFileError::Exists { path: path.to_owned() },
            _ => io(source),
        });
    }
    if force {
        std::fs::rename(&staging, path).map_err(|source| {
            let _ = std::fs::remove_file(&staging);
            io(source)
        })?;
    }
    Ok(())
}

/// A file beside `path` for [`generate`] to write before renaming it over `path`.
fn staging_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(format!(".new-{}", std::process::id()));
    path.with_file_name(name)
}

/// Creates `path` (it must not exist) with mode 0600 and writes `contents` to it.
fn write_private(path: &Path, contents: &[u8]) -> std::io::Result<()> {
    let mut file = OpenOptions::new().write(true).create_new(true).mode(0o600).open(path)?;
    // The umask can only clear bits; set them exactly in case it cleared the owner's.
    file.set_permissions(std::fs::Permissions::from_mode(0o600))?;
    file.write_all(contents)?;
    file.sync_all()
}

/// Reads the key of `path`, refusing a file that group or others can access or that does
/// not hold exactly 64 hexadecimal characters (a final line end is allowed).
pub fn load(path: &Path) -> Result<SigningKey, KeyFileError> {
    let io = |source| KeyFileError::Io { path: path.to_owned(), source };
    let mut file = File::open(path).map_err(io)?;
    let mode = file.metadata().map_err(io)?.permissions().mode() & 0o7777;
    if mode & SHARED_BITS != 0 {
        return Err(KeyFileError::Permissions { path: path.to_owned(), mode });
    }
    // A key line is 65 bytes: read one more than the longest allowed to see a longer file.
    let mut text = Vec::with_capacity(68);
    (&mut file).take(68).read_to_end(&mut text).map_err(io)?;
    let key = parse(&text).map_err(|found| KeyFileError::Format { path: path.to_owned(), found });
    text.fill(0);
    key
}

/// The key of a key file's contents, or what they hold instead, in words.
fn parse(text: &[u8]) -> Result<SigningKey, String> {
    let line = text.strip_suffix(b"\n").map(|l| l.strip_suffix(b"\r").unwrap_or(l)).unwrap_or(text);
    if let Some(at) = line.iter().position(|b| !b.is_ascii_hexdigit()) {
        let what = match line[at] {
            b'\n' => "a second line".to_owned(),
            b if b.is_ascii_graphic() || b == b' ' => format!("{:?}", char::from(b)),
            b => format!("byte 0x{b:02x}"),
        };
        return Err(format!("{what} at character {}, not a hexadecimal digit", at + 1));
    }
    if line.len() != 2 * KEY_BYTES {
        let more = if text.len() >= 68 { " or more" } else { "" };
        return Err(format!("{} hexadecimal characters{more}", line.len()));
    }
    let mut bytes = [0u8; KEY_BYTES];
    for (k, pair) in line.chunks_exact(2).enumerate() {
        bytes[k] = (digit(pair[0]) << 4) | digit(pair[1]);
    }
    Ok(SigningKey(bytes))
}

/// The value of one hexadecimal digit (checked by the caller).
fn digit(c: u8) -> u8 {
    match c {
        b'0'..=b'9' => c - b'0',
        b'a'..=b'f' => c - b'a' + 10,
        b'A'..=b'F' => c - b'A' + 10,
        _ => 0,
    }
}

/// Lower-case hexadecimal of `bytes`.
fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("formation-keyfile-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_generated_key_is_private_one_line_and_loads() {
        let dir = scratch("generate");
        let path = dir.join("fleet.key");
        generate(&path, false).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.len(), 65, "{text:?}");
        assert!(text.ends_with('\n') && text[..64].bytes().all(|b| b.is_ascii_hexdigit()));
        assert_eq!(std::fs::metadata(&path).unwrap().permissions().mode() & 0o777, 0o600);
        let key = load(&path).unwrap();
        assert_eq!(hex(key.bytes()), text[..64]);
        assert_eq!(format!("{key:?}"), "SigningKey(..)");

        let error = generate(&path, false).unwrap_err();
        assert!(matches!(error, KeyFileError::Exists { .. }), "{error}");
        assert!(error.to_string().contains("--force"), "{error}");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), text, "not overwritten");

        // --force replaces it with a new key, still 0600 even over a wider file.
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        generate(&path, true).unwrap();
        assert_ne!(std::fs::read_to_string(&path).unwrap(), text);
        assert_eq!(std::fs::metadata(&path).unwrap().permissions().mode() & 0o777, 0o600);
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1, "no staging file left");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_shared_key_file_is_refused_with_its_mode_and_the_fix() {
        let dir = scratch("mode");
        let path = dir.join("k.hex");
        std::fs::write(&path, format!("{}\n", "ab".repeat(32))).unwrap();
        for mode in [0o644, 0o640, 0o604, 0o620, 0o601] {
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode)).unwrap();
            let message = load(&path).unwrap_err().to_string();
            let shown = format!("mode {mode:04o}");
            assert!(message.contains(&shown) && message.contains("chmod 600"), "{message}");
            assert!(message.contains(&path.display().to_string()), "{message}");
        }
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o400)).unwrap();
        assert_eq!(load(&path).unwrap().bytes(), &[0xab; 32]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_malformed_key_says_what_was_found() {
        let key = "0123456789abcdefABCDEF0123456789abcdef0123456789abcdef0123456789";
        assert_eq!(parse(key.as_bytes()).unwrap().bytes()[..3], [0x01, 0x23, 0x45]);
        assert_eq!(parse(format!("{key}\r\n").as_bytes()).unwrap().bytes()[7], 0xef);
        assert_eq!(parse(b"abc").unwrap_err(), "3 hexadecimal characters");
        assert_eq!(parse(b"").unwrap_err(), "0 hexadecimal characters");
        assert_eq!(parse("a".repeat(70).as_bytes()).unwrap_err(), "70 hexadecimal characters or more");
        assert_eq!(parse(b"12 34").unwrap_err(), "' ' at character 3, not a hexadecimal digit");
        assert_eq!(parse(b"12g4").unwrap_err(), "'g' at character 3, not a hexadecimal digit");
        assert_eq!(
            parse(format!("{key}\n{key}\n").as_bytes()).unwrap_err(),
            "a second line at character 65, not a hexadecimal digit"
        );
        assert_eq!(parse(&[0x31, 0xff]).unwrap_err(), "byte 0xff at character 2, not a hexadecimal digit");
    }

    #[test]
    fn a_missing_key_file_names_the_path_and_the_os_error() {
        let path = Path::new("/nonexistent/formation.key");
        let error = load(path).unwrap_err();
        assert!(error.to_string().contains("/nonexistent/formation.key"), "{error}");
        assert!(std::error::Error::source(&error).is_some());
    }
}
