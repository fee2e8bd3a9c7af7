//! The simulated rig and what runs around it: `graft-sim` frames published as a camera and
//! LiDAR driver would ([`rig`]) and a slower machine emulated on this one ([`slow_cpu`]);
//! graftd as a child process beside them comes from `graft-harness`. The binaries
//! `graft-rig`, `graft-demo` and `graft-slow-cpu` are thin CLIs over these; the end-to-end
//! tests and bench link them.

#![warn(missing_docs)]
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod rig;
pub mod slow_cpu;
