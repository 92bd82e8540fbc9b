//! Pure kernels of thermoflow: camera models, rig kinematics, visibility,
//! sampling and radiometry. Nothing here touches the file system or timely.
//!
//! Frames (DESIGN §3):
//!
//! ```text
//!   Lidar ──world_from_lidar (rig kinematics, per scan)──► World ──room_from_world (station)──► Room
//!     │
//!     └──camera_from_lidar (extrinsics: X_C = R·X_L + t)──► RgbCam / TirCam   (OpenCV: x right, y down, z forward)
//! ```
#![warn(missing_docs)]

pub mod camera;
pub mod chessboard;
pub mod clustering;
pub mod elements;
pub mod frames;
pub mod fusion;
pub mod intrinsics;
pub mod metrics;
pub mod planning;
pub mod pnp;
pub mod radiometry;
pub mod registration;
pub mod rig;
pub mod sampling;
pub mod selection;
pub mod targets;
pub mod visibility;
