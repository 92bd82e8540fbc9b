//! The per-scan stages: load, register, surface, project RGB and TIR, fuse, Planck, write.
pub mod process;
