//! Arrow schemas of every output table (docs/tables.md), in one place.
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

/// `registration/part-0.parquet` (pipelines with `refine = "encoders"`): one row per scan
/// of a room registered by its encoder errors.
pub fn registration() -> SchemaRef {
    static S: OnceLock<SchemaRef> = OnceLock::new();
    S.get_or_init(|| {
        use DataType::*;
        Arc::new(Schema::new(vec![
            f("room", Utf8, false),
            f("scan", Utf8, false),
            f("yaw_correction_deg", Float64, false),
            f("pitch_correction_deg", Float64, false),
            f("rms_m", Float64, false),
            f("pairs", UInt64, false),
            f("iterations", UInt32, false),
            f("converged", Boolean, false),
            f("held", Boolean, false),
            f("reference", Boolean, false),
        ]))
    })
    .clone()
}

/// `elements/room=<room>/part-0.parquet`: one row per detected element.
pub fn elements() -> SchemaRef {
    static S: OnceLock<SchemaRef> = OnceLock::new();
    S.get_or_init(|| {
        use DataType::*;
        let mut fields = vec![f("element", UInt32, false), f("kind", Utf8, false), f("n_points", UInt32, false)];
        for c in ["cx", "cy", "cz", "x_min", "y_min", "z_min", "x_max", "y_max", "z_max"] {
            fields.push(f(c, Float64, false));
        }
        for c in ["t_mean_c", "t_min_c", "t_max_c"] {
            fields.push(f(c, Float32, false));
        }
        fields.push(f("n_scans", UInt32, false));
        Arc::new(Schema::new(fields))
    })
    .clone()
}

/// `element_points/room=<room>/part-0.parquet`: the points of each element.
pub fn element_points() -> SchemaRef {
    static S: OnceLock<SchemaRef> = OnceLock::new();
    S.get_or_init(|| {
        use DataType::*;
        Arc::new(Schema::new(vec![f("scan", Utf8, false), f("point", UInt32, false), f("element", UInt32, false)]))
    })
    .clone()
}
