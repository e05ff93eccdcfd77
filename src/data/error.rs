//! The one error type of the `data` module: every variant names the file it is about.
use std::path::{Path, PathBuf};

/// A file could not be read, written or understood.
///
/// The message always starts with the file's path, then says what is wrong with it.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The operating system refused to read or write the file (missing, permissions, ...).
    #[error("{}: {source}", .path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The file has the wrong length for its format (truncated or too long).
    #[error("{}: {what} must be {expected} bytes, found {actual} ({})", .path.display(), size_hint(*.expected, *.actual))]
    Size {
        path: PathBuf,
        /// What the file should hold, e.g. "a bit-packed voxel grid".
        what: String,
        expected: u64,
        actual: u64,
    },
    /// The file's length is not a whole number of records.
    #[error("{}: {actual} bytes is not a whole number of {record_bytes}-byte {what} (truncated?)", .path.display())]
    Records {
        path: PathBuf,
        what: &'static str,
        record_bytes: u64,
        actual: u64,
    },
    /// A label id that the dataset's label map does not know.
    #[error("{}: label id {id} is not in the {dataset} label map", .path.display())]
    UnknownLabel {
        path: PathBuf,
        id: u32,
        dataset: &'static str,
    },
    /// A line of a text file that does not parse.
    #[error("{}:{line}: {message}", .path.display())]
    Parse {
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        message: String,
    },
    /// A required entry is absent from the file.
    #[error("{}: {message}", .path.display())]
    Missing { path: PathBuf, message: String },
    /// Anything else wrong with the contents (bad header, wrong pixel format, ...).
    #[error("{}: {message}", .path.display())]
    Format { path: PathBuf, message: String },
}

fn size_hint(expected: u64, actual: u64) -> &'static str {
    if actual < expected {
        "truncated"
    } else {
        "too long"
    }
}

impl DataError {
    /// An [`DataError::Io`] for `path`.
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        DataError::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    /// A [`DataError::Format`] for `path`.
    pub fn format(path: &Path, message: impl Into<String>) -> Self {
        DataError::Format {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }

    /// A [`DataError::Parse`] for line `line` (1-based) of `path`.
    pub fn parse(path: &Path, line: usize, message: impl Into<String>) -> Self {
        DataError::Parse {
            path: path.to_path_buf(),
            line,
            message: message.into(),
        }
    }
}

/// Reads a whole file, naming it in the error.
pub fn read_file(path: &Path) -> Result<Vec<u8>, DataError> {
    std::fs::read(path).map_err(|e| DataError::io(path, e))
}

/// Reads a whole UTF-8 text file, naming it in the error.
pub fn read_text(path: &Path) -> Result<String, DataError> {
    let bytes = read_file(path)?;
    String::from_utf8(bytes).map_err(|e| {
        DataError::format(
            path,
            format!("not UTF-8 text (byte {})", e.utf8_error().valid_up_to()),
        )
    })
}

/// Checks that `bytes` has exactly `expected` bytes.
pub fn check_size(path: &Path, what: &str, bytes: &[u8], expected: usize) -> Result<(), DataError> {
    if bytes.len() == expected {
        Ok(())
    } else {
        Err(DataError::Size {
            path: path.to_path_buf(),
            what: what.to_string(),
            expected: expected as u64,
            actual: bytes.len() as u64,
        })
    }
}

/// Checks that `bytes` is a whole number of `record_bytes`-byte records.
pub fn check_records(
    path: &Path,
    what: &'static str,
    bytes: &[u8],
    record_bytes: usize,
) -> Result<usize, DataError> {
    if bytes.len().is_multiple_of(record_bytes) {
        Ok(bytes.len() / record_bytes)
    } else {
        Err(DataError::Records {
            path: path.to_path_buf(),
            what,
            record_bytes: record_bytes as u64,
            actual: bytes.len() as u64,
        })
    }
}
