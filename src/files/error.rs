//! [`FileError`]: one clear line naming the file, then where in it (JSON path or line and
//! column), then what is wrong.

use std::fmt;
use std::io;

/// What was being done when an I/O error happened.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IoOp {
    /// Opening or reading the file.
    Read,
    /// Creating or writing the temporary file next to the target.
    Write,
    /// Flushing the temporary file to disk.
    Sync,
    /// Renaming the temporary file over the target.
    Rename,
}

impl fmt::Display for IoOp {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            IoOp::Read => "cannot read",
            IoOp::Write => "cannot write",
            IoOp::Sync => "cannot flush to disk",
            IoOp::Rename => "cannot replace the file",
        })
    }
}

/// Why a railcal file could not be read or written.
///
/// Its `Display` is one line: the file, then the JSON path of the offending field (or the
/// line and column of a syntax error), then the problem, e.g.
/// `paper.json: stops[2].scans[0].range_mm[5]: expected a number, found a string "abc"`.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FileError {
    /// The operating system refused to read or write the file.
    #[error("{file}: {op}: {source}")]
    Io {
        /// The file, as given.
        file: String,
        /// What was being done.
        op: IoOp,
        /// The OS error.
        #[source]
        source: io::Error,
    },
    /// The file holds nothing but whitespace.
    #[error("{file}: the file is empty")]
    Empty {
        /// The file, as given.
        file: String,
    },
    /// The bytes are not well-formed JSON (this includes a truncated file).
    #[error("{file}: line {line}, column {column}: {message}{}", in_path(path))]
    Syntax {
        /// The file, as given.
        file: String,
        /// 1-based line of the error.
        line: usize,
        /// 1-based column (byte) of the error.
        column: usize,
        /// What is wrong.
        message: String,
        /// JSON path of the value being read when the error happened, when known.
        path: Option<String>,
    },
    /// Well-formed JSON that breaks the contract: a wrong type, a missing field, a bad value.
    #[error("{file}: {}{message}", with_colon(path))]
    Invalid {
        /// The file, as given.
        file: String,
        /// JSON path of the offending field, e.g. `stops[2].rail_mm`; empty for the top level.
        path: String,
        /// What is wrong.
        message: String,
        /// Line and column where the value was read, when known.
        position: Option<(usize, usize)>,
    },
    /// A point cloud (PLY, PCD) that cannot be read, or points that cannot be written.
    #[error("{file}: {message}")]
    Cloud {
        /// The file, as given.
        file: String,
        /// What is wrong.
        message: String,
    },
}

fn in_path(path: &Option<String>) -> String {
    match path {
        Some(p) if !p.is_empty() => format!(" (in {p})"),
        _ => String::new(),
    }
}

fn with_colon(path: &str) -> String {
    if path.is_empty() {
        String::new()
    } else {
        format!("{path}: ")
    }
}

impl FileError {
    /// The file the error is about, as it was given.
    pub fn file(&self) -> &str {
        match self {
            FileError::Io { file, .. }
            | FileError::Empty { file }
            | FileError::Syntax { file, .. }
            | FileError::Invalid { file, .. }
            | FileError::Cloud { file, .. } => file,
        }
    }

    /// The JSON path of the offending field (`stops[2].scans[0].range_mm[5]`), when the error
    /// is about one. `None` for I/O errors, empty files, errors about the top level itself
    /// and syntax errors outside any field.
    pub fn json_path(&self) -> Option<&str> {
        match self {
            FileError::Invalid { path, .. } if !path.is_empty() => Some(path),
            FileError::Syntax { path: Some(p), .. } if !p.is_empty() => Some(p),
            _ => None,
        }
    }

    /// Line and column (1-based) of a syntax error, or of the value a type error is about.
    pub fn line_column(&self) -> Option<(usize, usize)> {
        match self {
            FileError::Syntax { line, column, .. } => Some((*line, *column)),
            FileError::Invalid { position, .. } => *position,
            _ => None,
        }
    }

    /// The problem alone, without the file and the location.
    pub fn message(&self) -> String {
        match self {
            FileError::Io { op, source, .. } => format!("{op}: {source}"),
            FileError::Empty { .. } => "the file is empty".to_owned(),
            FileError::Syntax { message, .. }
            | FileError::Invalid { message, .. }
            | FileError::Cloud { message, .. } => message.clone(),
        }
    }

    /// Whether this is a syntax error (malformed or truncated JSON).
    pub fn is_syntax(&self) -> bool {
        matches!(self, FileError::Syntax { .. })
    }

    pub(crate) fn io(file: &str, op: IoOp, source: io::Error) -> Self {
        FileError::Io {
            file: file.to_owned(),
            op,
            source,
        }
    }
}

/// A contract violation found after parsing: a JSON path and a message, not yet tied to a
/// file name.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Invalid {
    pub path: String,
    pub message: String,
}

impl Invalid {
    pub(crate) fn new(path: impl Into<String>, message: impl Into<String>) -> Self {
        Invalid {
            path: path.into(),
            message: message.into(),
        }
    }

    pub(crate) fn in_file(self, file: &str) -> FileError {
        FileError::Invalid {
            file: file.to_owned(),
            path: self.path,
            message: self.message,
            position: None,
        }
    }
}

impl fmt::Display for Invalid {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}{}", with_colon(&self.path), self.message)
    }
}
