//! The integration tests, one module per area, in one test binary (one link,
//! one process). Only tests that need a process of their own live beside
//! it: the counting allocator (`steady_state_alloc`), the thread-join check
//! (`session_threads`) and the C examples (`c_api`).

#[path = "../common/mod.rs"]
mod common;

mod cli;
mod cli_autoselect;
mod crops_kitti;
mod determinism;
mod eval_selfcheck;
mod fixtures;
mod forward_inputs;
mod geometry_shapely;
mod hardening;
mod kalman_kitti;
mod layering;
mod lsap_scipy;
mod malformed_weights;
mod plot;
mod record_replay;
mod tracker_api;
mod tracking_golden;
mod verify_cli;
