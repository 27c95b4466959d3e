//! Reading and writing the version-1 JSON contract (docs/formats.md).
