//! Sensor files in: LiDAR point clouds (PLY, PCD, E57, Parquet, LAS), RGB and 16-bit TIR images,
//! FLIR radiometric JPEGs, COLMAP sparse models.
pub mod capture_time;
pub mod colmap;
pub mod e57;
pub mod flir;
pub mod guard;
pub mod images;
pub mod lidar;
pub mod pcd;
pub mod ply;
pub mod points;
