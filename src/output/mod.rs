//! Tables out: where each file lives, the Arrow schemas, the records of a scan, the atomic
//! Parquet/JSON sink, reading our own tables back, and the output directory's lock.
pub mod layout;
pub mod lock;
pub mod read;
pub mod records;
pub mod schema;
pub mod sink;
