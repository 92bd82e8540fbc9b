//! Sensor files in: LiDAR point clouds (PLY, PCD, Parquet, LAS), RGB and 16-bit TIR images,
//! FLIR radiometric JPEGs.
pub mod flir;
pub mod guard;
pub mod images;
pub mod lidar;
pub mod pcd;
pub mod ply;
pub mod points;
