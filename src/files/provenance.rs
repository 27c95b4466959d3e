//! A calibration's provenance: when it was made, by which railcal, from which session file
//! (its name and the SHA-256 of its bytes) and with which options.

use std::path::Path;

use sha2::{Digest, Sha256};

use super::error::{FileError, IoOp};
use crate::model::Provenance;

/// Lower-case hex SHA-256 of `bytes`.
#[must_use]
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

fn hex(digest: &[u8]) -> String {
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// The provenance of a calibration solved now from the session file at `session` with
/// `options`.
///
/// The file is hashed as it is read, a buffer at a time: the session it holds is in memory
/// already, and a second copy of its bytes would be the calibration's largest allocation.
///
/// # Errors
/// The session file cannot be read (to hash it).
pub fn provenance_of(
    session: &Path,
    options: serde_json::Map<String, serde_json::Value>,
) -> Result<Provenance, FileError> {
    let name = session.display().to_string();
    let read_error = |e| FileError::io(&name, IoOp::Read, e);
    let mut file = std::fs::File::open(session).map_err(read_error)?;
    let mut hasher = Sha256::new();
    std::io::copy(&mut file, &mut hasher).map_err(read_error)?;
    Ok(Provenance {
        session_file: session
            .file_name()
            .map(|n| n.to_string_lossy().into_owned()),
        session_sha256: Some(hex(&hasher.finalize())),
        ..provenance_now(options)
    })
}

/// The provenance of a calibration solved now from a session that has no file (a capture
/// not yet saved).
#[must_use]
pub fn provenance_now(options: serde_json::Map<String, serde_json::Value>) -> Provenance {
    Provenance {
        created_utc: crate::report::rfc3339_now(),
        software: format!("railcal {}", env!("CARGO_PKG_VERSION")),
        session_file: None,
        session_sha256: None,
        options,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sha256_of_known_inputs() {
        // FIPS 180-2 examples.
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        assert_eq!(
            sha256_hex(b""),
            "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
        );
    }

    #[test]
    fn a_session_file_is_hashed_as_read_and_a_missing_one_is_an_io_error() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("s.session.json");
        // Larger than any copy buffer, not a multiple of the block size.
        let bytes: Vec<u8> = (0..200_003u32).map(|i| (i * 7 % 251) as u8).collect();
        std::fs::write(&path, &bytes).expect("write");
        let p = provenance_of(&path, serde_json::Map::new()).expect("provenance");
        assert_eq!(p.session_sha256, Some(sha256_hex(&bytes)));
        assert_eq!(p.session_file.as_deref(), Some("s.session.json"));
        let missing = dir.path().join("gone.session.json");
        let err = provenance_of(&missing, serde_json::Map::new()).expect_err("missing");
        assert!(
            matches!(&err, FileError::Io { op: IoOp::Read, .. }),
            "{err:?}"
        );
    }
}
