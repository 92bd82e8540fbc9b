//! Reruns: content keys of inputs and parameters stored with every partition (lineage),
//! the plan of what a rerun recomputes, and the caches kept beside the output.
pub mod lineage;
pub mod meshcache;
pub mod weightcache;
