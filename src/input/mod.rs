//! Sensor files in: LiDAR point clouds (PLY, Parquet, LAS), RGB and 16-bit TIR images,
//! FLIR radiometric JPEGs.
pub mod flir;
pub mod guard;
pub mod images;
pub mod lidar;
pub mod ply;
pub mod points;
