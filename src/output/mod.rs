//! Tables out: where each file lives, the Arrow schemas, the records of a scan, the atomic
//! Parquet/JSON sink, and reading our own tables back.
pub mod layout;
pub mod read;
pub mod records;
pub mod schema;
pub mod sink;
