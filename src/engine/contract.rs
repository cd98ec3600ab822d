//! The model contract's shared vocabulary (MODEL.md sections 1-2): the
//! layouts of 3D and 2D boxes, theta wrapping as the networks see it, and
//! the file version. The model, the GNN and the forward pass all use it,
//! so it sits below them.

/// Width of a 3D box `[x, y, z, l, w, h, theta, score]`.
pub const BOX3D: usize = 8;
/// Width of a 2D box `[xc, yc, w, h]`.
pub const BOX2D: usize = 4;
/// Column of `theta` in a 3D box.
pub const BOX3D_THETA: usize = 6;

/// MODEL.md section 2 in f32, as the networks see theta: outside
/// `[-pi, pi]` (f32 `pi`) it becomes `theta - 2 pi k`, `k = round(theta /
/// 2 pi)` (half away from zero, f32 `2 pi`), a product then a difference;
/// values inside are returned bit for bit. The PyTorch reference does the
/// same; the pipeline's f64 twin is `pipeline::geometry::wrap_angle`.
pub fn wrap_theta(theta: f32) -> f32 {
    use std::f32::consts::{PI, TAU};
    if theta.abs() > PI {
        theta - TAU * (theta / TAU).round()
    } else {
        theta
    }
}

/// Contract version of a weights file (MODEL.md section 1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Version {
    V1,
    /// Adds geometric edge features, `selection_gates` and `report_score`.
    V2,
}
