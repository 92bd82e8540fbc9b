//! The timely dataflow that runs the stages over a campaign, a whole run, and watch mode.
mod admission;
pub mod cluster;
pub mod dataflow;
pub mod layout;
pub mod loader;
pub mod run;
pub mod watch;
