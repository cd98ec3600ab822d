//! The inference engine: weights files, dense kernels and activations,
//! the layers, the validated model and its forward pass, AutoSelect, the
//! GNN and the assignment, and seeded synthetic models for benchmarks. It knows tensors and boxes as plain numbers; nothing here
//! reads sensor formats or runs the tracking management.

pub mod activation;
pub mod contract;
pub mod gnn;
pub mod im2col;
pub mod kernels;
pub mod layers;
pub mod matching;
pub mod model;
pub mod packed;
pub mod parallel;
pub mod selection;
pub mod synthetic;
pub mod weights;
pub mod winograd;
