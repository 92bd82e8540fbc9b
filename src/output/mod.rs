//! Tables out: the Arrow schemas of every output table and the atomic Parquet/JSON sink.
pub mod schema;
pub mod sink;
