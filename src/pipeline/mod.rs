//! The geometry between sensors and networks (MODEL.md section 7): boxes,
//! corners, projection and IoU, and the 2D boxes, point crops and image
//! crops the feature branches take.

pub mod crops;
pub mod geometry;
