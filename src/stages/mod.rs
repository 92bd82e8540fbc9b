//! The per-scan stages (load, register, surface, project RGB and TIR, fuse, Planck, write) and
//! the registration from a room's scans (head self-calibration).
pub mod head;
pub mod process;
