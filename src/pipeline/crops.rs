//! The geometry pipeline in front of the networks (MODEL.md section 7):
//! the projected 2D box of a 3D box, LiDAR points to rectified camera
//! coordinates, point crops in the box frame and bilinear image crops
//! (calibration files and PNG frames are read by the KITTI layer).
//!
//! Every function writes into caller-provided buffers and never panics:
//! non-finite boxes give empty crops (zeros), images and calibrations are
//! validated when they are made.
//!
//! Numerics, shared with the PyTorch reference (`tools/reference/crops.py`):
//! point transforms run in f64 with the sums in index order, the box frame
//! uses `sin`/`cos` of the yaw, and a crop point is rounded to f32 only
//! when written. Image crops follow `F.interpolate(mode="bilinear",
//! align_corners=False)` on the window scaled to `[0, 1]`, in f32.

pub use crate::engine::layers::pointnet::POINT_WIDTH;
use crate::pipeline::geometry::{project_to_image, xyxy_to_cxcywh, Box3d};
use crate::sensor::{Calib, Image};

/// The 2D box `[x1, y1, x2, y2]` of a 3D box: its corners projected with
/// `P2`, not clipped to the image.
pub fn projected_xyxy(b: &Box3d, calib: &Calib) -> [f64; 4] {
    project_to_image(b, &calib.p2)
}

/// The network's `b2 = [xc, yc, w, h]` of a 3D box (MODEL.md section 7).
pub fn box2d(b: &Box3d, calib: &Calib) -> [f64; 4] {
    xyxy_to_cxcywh(projected_xyxy(b, calib))
}

/// Maps a LiDAR scan `[n, 4]` (x, y, z, reflectance) into rectified camera
/// coordinates with `velo_to_rect` (see [`Calib::velo_to_rect`]);
/// `out` is cleared and receives `[x, y, z, reflectance]` per point, in scan
/// order, in f64.
pub fn scan_to_rect(scan: &[[f32; 4]], velo_to_rect: &[[f64; 4]; 3], out: &mut Vec<[f64; 4]>) {
    out.clear();
    out.extend(scan.iter().map(|p| {
        let (x, y, z) = (f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let row = |r: &[f64; 4]| r[0] * x + r[1] * y + r[2] * z + r[3];
        [
            row(&velo_to_rect[0]),
            row(&velo_to_rect[1]),
            row(&velo_to_rect[2]),
            f64::from(p[3]),
        ]
    }));
}

/// The point crop `[P, 4]` of box `b` from points already in rectified
/// camera coordinates (see [`scan_to_rect`]). A point is inside when, in
/// the box frame `q = R_y(theta)^T (p - (x, y, z))`, `|q_x| <= l/2`,
/// `-h <= q_y <= 0` and `|q_z| <= w/2`; of the `n` inside points (scan
/// order) those at `floor(k n / P)`, `k = 0..P`, are written as
/// `[q_x, q_y + h/2, q_z, reflectance]`. `n = 0`, `P = 0` or a non-finite
/// box gives zeros. Returns `n`. `out` must hold `P * 4` values (`P` is
/// `out.len() / 4`).
pub fn point_crop(points: &[[f64; 4]], b: &Box3d, out: &mut [f32]) -> usize {
    out.fill(0.0);
    let p = out.len() / POINT_WIDTH;
    if p == 0 || !b.is_finite() {
        return 0;
    }
    let (s, c) = (b.ry.sin(), b.ry.cos());
    let frame = |pt: &[f64; 4]| -> Option<[f64; 3]> {
        let (dx, dy, dz) = (pt[0] - b.x, pt[1] - b.y, pt[2] - b.z);
        let q = [c * dx - s * dz, dy, s * dx + c * dz];
        let inside =
            q[0].abs() <= b.l / 2.0 && -b.h <= q[1] && q[1] <= 0.0 && q[2].abs() <= b.w / 2.0;
        inside.then_some(q)
    };
    let n = points.iter().filter(|pt| frame(pt).is_some()).count();
    if n == 0 {
        return 0;
    }
    // floor(k n / P) is non-decreasing in k: walk the inside points once and
    // write each as often as it is picked (more than once when n < P).
    let mut k = 0;
    let pick = |k: usize| (k as u128 * n as u128 / p as u128) as usize;
    for (rank, (pt, q)) in points
        .iter()
        .filter_map(|pt| frame(pt).map(|q| (pt, q)))
        .enumerate()
    {
        while k < p && pick(k) == rank {
            out[k * POINT_WIDTH..(k + 1) * POINT_WIDTH].copy_from_slice(&[
                q[0] as f32,
                (q[1] + b.h / 2.0) as f32,
                q[2] as f32,
                pt[3] as f32,
            ]);
            k += 1;
        }
        if k == p {
            break;
        }
    }
    n
}

/// The pixel window `[floor(x1), ceil(x2)) x [floor(y1), ceil(y2))` of a 2D
/// box `[x1, y1, x2, y2]` clipped to the image, as `(x0, y0, w, h)`; `None`
/// when it is empty or the box is not finite.
pub fn crop_window(
    xyxy: [f64; 4],
    width: usize,
    height: usize,
) -> Option<(usize, usize, usize, usize)> {
    if xyxy.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let (w, h) = (width as f64, height as f64);
    let (x1, x2) = (xyxy[0].clamp(0.0, w), xyxy[2].clamp(0.0, w));
    let (y1, y2) = (xyxy[1].clamp(0.0, h), xyxy[3].clamp(0.0, h));
    let (c0, c1) = (x1.floor() as usize, x2.ceil() as usize);
    let (r0, r1) = (y1.floor() as usize, y2.ceil() as usize);
    (c1 > c0 && r1 > r0).then_some((c0, r0, c1 - c0, r1 - r0))
}

/// Source index and weights of PyTorch's `align_corners=False` linear
/// resampling of `input` samples to `output`, for output sample `dst`:
/// `(i0, i1, w0, w1)` with the value `w0 * x[i0] + w1 * x[i1]`.
fn linear_tap(input: usize, output: usize, dst: usize) -> (usize, usize, f32, f32) {
    let scale = input as f32 / output as f32;
    let src = (scale * (dst as f32 + 0.5) - 0.5).max(0.0);
    let i0 = (src as usize).min(input - 1);
    let i1 = if i0 < input - 1 { i0 + 1 } else { i0 };
    let w1 = (src - i0 as f32).clamp(0.0, 1.0);
    (i0, i1, 1.0 - w1, w1)
}

/// The image crop `[3, S, S]` (CHW, RGB in `[0, 1]`) of the 2D box `xyxy`:
/// its clipped pixel window (see [`crop_window`]) resized bilinearly to
/// `S x S` as `F.interpolate(mode="bilinear", align_corners=False)`. An
/// empty window gives zeros. `S` is taken from `out.len() = 3 S^2`.
pub fn image_crop(image: &Image, xyxy: [f64; 4], out: &mut [f32]) {
    out.fill(0.0);
    let s = (out.len() / 3).isqrt();
    if s == 0 || 3 * s * s != out.len() {
        return;
    }
    let Some((x0, y0, w, h)) = crop_window(xyxy, image.width(), image.height()) else {
        return;
    };
    for (c, plane) in out.chunks_exact_mut(s * s).enumerate() {
        for (oy, row) in plane.chunks_exact_mut(s).enumerate() {
            let (r0, r1, h0, h1) = linear_tap(h, s, oy);
            for (ox, v) in row.iter_mut().enumerate() {
                let (c0, c1, w0, w1) = linear_tap(w, s, ox);
                let px = |r: usize, col: usize| image.value(x0 + col, y0 + r, c);
                *v = h0 * (w0 * px(r0, c0) + w1 * px(r0, c1))
                    + h1 * (w0 * px(r1, c0) + w1 * px(r1, c1));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_box() -> Box3d {
        Box3d {
            x: 0.0,
            y: 0.0,
            z: 10.0,
            l: 2.0,
            w: 1.0,
            h: 1.0,
            ry: 0.0,
        }
    }

    #[test]
    fn point_crop_subsamples_by_floor_rule() {
        // Five inside points (ranks 0..5) and outside ones; P = 3 picks
        // ranks floor(0*5/3)=0, floor(5/3)=1, floor(10/3)=3.
        let inside = |k: f64| [0.1 * k, -0.5, 10.0, k];
        let outside = [5.0, -0.5, 10.0, 99.0];
        let pts = [
            inside(0.0),
            outside,
            inside(1.0),
            inside(2.0),
            outside,
            inside(3.0),
            inside(4.0),
        ];
        let mut out = [0.0f32; 12];
        assert_eq!(point_crop(&pts, &unit_box(), &mut out), 5);
        let r: Vec<f32> = out.chunks(4).map(|p| p[3]).collect();
        assert_eq!(r, [0.0, 1.0, 3.0]);
        // y is shifted by h/2: -0.5 + 0.5 = 0.
        assert_eq!(out[1], 0.0);
        // n < P repeats points: n = 2, P = 4 -> ranks 0, 0, 1, 1.
        let mut out = [0.0f32; 16];
        assert_eq!(point_crop(&pts[..3], &unit_box(), &mut out), 2);
        let r: Vec<f32> = out.chunks(4).map(|p| p[3]).collect();
        assert_eq!(r, [0.0, 0.0, 1.0, 1.0]);
        // No inside point: zeros.
        let mut out = [7.0f32; 8];
        assert_eq!(point_crop(&[outside], &unit_box(), &mut out), 0);
        assert!(out.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn crop_window_clips_and_rounds_outwards() {
        assert_eq!(
            crop_window([1.5, 2.2, 4.1, 3.0], 10, 10),
            Some((1, 2, 4, 1))
        );
        assert_eq!(
            crop_window([-5.0, -5.0, 2.5, 20.0], 10, 8),
            Some((0, 0, 3, 8))
        );
        assert_eq!(crop_window([-5.0, 0.0, -1.0, 5.0], 10, 8), None);
        assert_eq!(crop_window([f64::NAN, 0.0, 1.0, 5.0], 10, 8), None);
    }

    #[test]
    fn image_crop_of_a_constant_window_is_constant() {
        let data = vec![51u8; 4 * 3 * 5]; // 51 / 255 = 0.2
        let image = Image::new(4, 5, 12, &data).unwrap();
        let mut out = vec![0.0; 3 * 3 * 3];
        image_crop(&image, [0.0, 0.0, 4.0, 5.0], &mut out);
        assert!(out.iter().all(|&v| (v - 0.2).abs() < 1e-6));
        image_crop(&image, [10.0, 0.0, 14.0, 5.0], &mut out);
        assert!(out.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn image_checks_its_buffer() {
        assert!(Image::new(4, 2, 11, &[0; 24]).is_err());
        assert!(Image::new(4, 2, 12, &[0; 23]).is_err());
        assert!(Image::new(4, 2, 16, &[0; 28]).is_ok());
        assert!(Image::new(usize::MAX, 2, 16, &[]).is_err());
    }
}
