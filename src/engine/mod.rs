//! The timely dataflow that runs the stages over a campaign, a whole run, and watch mode.
pub mod dataflow;
pub mod run;
pub mod watch;
