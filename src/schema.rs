//! Arrow schemas of every output table (DESIGN §4), in one place.
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use std::sync::{Arc, OnceLock};

fn f(name: &str, ty: DataType, nullable: bool) -> Field {
    Field::new(name, ty, nullable)
}

/// `points/room=<room>/scan=<scan>/part-0.parquet`: one row per input LiDAR point.
pub fn points() -> SchemaRef {
    static S: OnceLock<SchemaRef> = OnceLock::new();
    S.get_or_init(|| {
        use DataType::*;
        Arc::new(Schema::new(vec![
            f("point", UInt32, false),
            f("x", Float64, false),
            f("y", Float64, false),
            f("z", Float64, false),
            f("range_m", Float32, false),
            f("intensity", Float32, true),
            f("label", Int32, true),
            f("rgb_u", Float32, true),
            f("rgb_v", Float32, true),
            f("rgb_visible", Boolean, false),
            f("r", UInt8, true),
            f("g", UInt8, true),
            f("b", UInt8, true),
            f("tir_u", Float32, true),
            f("tir_v", Float32, true),
            f("tir_visible", Boolean, false),
            f("tir_raw", UInt16, true),
            f("emissivity", Float32, false),
            f("temperature_c", Float32, true),
        ]))
    })
    .clone()
}

/// `scans/part-0.parquet`: one row per processed scan.
pub fn scans() -> SchemaRef {
    static S: OnceLock<SchemaRef> = OnceLock::new();
    S.get_or_init(|| {
        use DataType::*;
        Arc::new(Schema::new(vec![
            f("room", Utf8, false),
            f("scan", Utf8, false),
            f("yaw_deg", Float64, false),
            f("pitch_deg", Float64, false),
            f("n_points", UInt64, false),
            f("n_rgb_visible", UInt64, false),
            f("n_tir_visible", UInt64, false),
            f("lidar_to_world", List(Arc::new(Field::new_list_field(Float64, false))), false),
        ]))
    })
    .clone()
}
