//! Geometry shared by the pipeline, the trackers and the evaluator: 3D boxes
//! in KITTI rectified camera coordinates, their corners, projection to the
//! image, and overlaps (3D IoU, BEV IoU, GIoU-3D, 2D IoU) and centre distance.
//!
//! Conventions (model contract, section 7): x right, y down, z forward. A box
//! stands on its bottom centre `(x, y, z)` and spans `[y - h, y]` vertically;
//! its footprint in the bird's-eye view (BEV) is the yaw-rotated `l x w`
//! rectangle in the `(x, z)` plane.
//!
//! Degenerate input never panics. A box is *valid* when all seven fields are
//! finite and `l`, `w`, `h` are `>= 0`. Overlaps involving an invalid box are
//! 0 (IoU) and -1 (GIoU); a valid box of zero volume overlaps nothing (IoU 0),
//! and when both boxes have zero union the GIoU is -1. [`project_to_image`]
//! of a box with a non-finite field, or with a non-finite `P2`, gives four
//! NaNs.

/// A 3D box in KITTI rectified camera coordinates (x right, y down, z
/// forward): `(x, y, z)` is the **bottom** centre, `ry` the yaw around the
/// camera y axis, `l`/`w`/`h` length (along the object's x), width (along
/// its z) and height.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Box3d {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub l: f64,
    pub w: f64,
    pub h: f64,
    pub ry: f64,
}

impl Box3d {
    /// True when every field is finite.
    pub fn is_finite(&self) -> bool {
        [self.x, self.y, self.z, self.l, self.w, self.h, self.ry]
            .iter()
            .all(|v| v.is_finite())
    }

    /// True when every field is finite and no size is negative.
    pub fn is_valid(&self) -> bool {
        self.is_finite() && self.l >= 0.0 && self.w >= 0.0 && self.h >= 0.0
    }

    /// Volume `l * w * h`.
    pub fn volume(&self) -> f64 {
        self.l * self.w * self.h
    }

    /// Geometric centre `(x, y - h/2, z)` (y points down).
    pub fn centre(&self) -> [f64; 3] {
        [self.x, self.y - self.h / 2.0, self.z]
    }

    /// The same box with its yaw wrapped into `[-pi, pi]` ([`wrap_angle`]).
    pub fn wrapped(&self) -> Box3d {
        Box3d {
            ry: wrap_angle(self.ry),
            ..*self
        }
    }
}

/// MODEL.md section 2: an orientation outside `[-pi, pi]` becomes
/// `theta - 2 pi k`, `k = round(theta / 2 pi)` (half away from zero), a
/// product then a difference; values inside are returned bit for bit, so
/// the same physical box gives the same result whatever turn it was given in.
/// For the pipeline's f64 geometry; the networks' f32 twin is
/// [`crate::engine::model::wrap_theta`].
pub fn wrap_angle(theta: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    if theta.abs() > PI {
        theta - TAU * (theta / TAU).round()
    } else {
        theta
    }
}

/// The eight corners of a box, in rectified camera coordinates.
///
/// Object-frame corners `(±l/2, {0, -h}, ±w/2)` are rotated by
/// `R_y(ry) = [[c, 0, s], [0, 1, 0], [-s, 0, c]]` and moved to `(x, y, z)`.
/// Order (object frame, the KITTI devkit's): corners 0-3 are the bottom face
/// (`y = 0`), 4-7 the top face (`y = -h`), each face as
/// `(+l/2, +w/2), (+l/2, -w/2), (-l/2, -w/2), (-l/2, +w/2)` in `(x, z)`;
/// corner `k + 4` is directly above corner `k`.
pub fn corners(b: &Box3d) -> [[f64; 3]; 8] {
    const SIGNS: [(f64, f64); 4] = [(1.0, 1.0), (1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0)];
    let (s, c) = b.ry.sin_cos();
    let mut out = [[0.0; 3]; 8];
    for (k, corner) in out.iter_mut().enumerate() {
        let (sx, sz) = SIGNS[k % 4];
        let ox = sx * b.l / 2.0;
        let oy = if k < 4 { 0.0 } else { -b.h };
        let oz = sz * b.w / 2.0;
        *corner = [b.x + c * ox + s * oz, b.y + oy, b.z - s * ox + c * oz];
    }
    out
}

/// Image-plane 2D box `[x1, y1, x2, y2]` of a 3D box: the eight corners are
/// projected with `p2` (3x4, rectified camera to image), the homogeneous
/// depth `p2[2] . (X, Y, Z, 1)` clamped to at least 0.1 m before dividing,
/// and the min/max taken. No clipping to the image. Non-finite input gives
/// `[NaN; 4]`.
pub fn project_to_image(b: &Box3d, p2: &[[f64; 4]; 3]) -> [f64; 4] {
    if !b.is_finite() || p2.iter().flatten().any(|v| !v.is_finite()) {
        return [f64::NAN; 4];
    }
    let row = |r: &[f64; 4], p: &[f64; 3]| r[0] * p[0] + r[1] * p[1] + r[2] * p[2] + r[3];
    let mut out = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for p in corners(b).iter() {
        let depth = row(&p2[2], p).max(0.1);
        let u = row(&p2[0], p) / depth;
        let v = row(&p2[1], p) / depth;
        out = [out[0].min(u), out[1].min(v), out[2].max(u), out[3].max(v)];
    }
    out
}

/// `[x1, y1, x2, y2]` to `[centre x, centre y, width, height]`.
pub fn xyxy_to_cxcywh(b: [f64; 4]) -> [f64; 4] {
    [
        (b[0] + b[2]) / 2.0,
        (b[1] + b[3]) / 2.0,
        b[2] - b[0],
        b[3] - b[1],
    ]
}

type Pt = [f64; 2];

/// Footprint corners in the BEV `(x, z)` plane, counter-clockwise (positive
/// signed area in `(x, z)` coordinates).
fn footprint(b: &Box3d) -> [Pt; 4] {
    let c = corners(b);
    let mut poly = [
        [c[0][0], c[0][2]],
        [c[1][0], c[1][2]],
        [c[2][0], c[2][2]],
        [c[3][0], c[3][2]],
    ];
    if signed_area(&poly) < 0.0 {
        poly.reverse();
    }
    poly
}

/// Shoelace signed area (positive when counter-clockwise).
fn signed_area(poly: &[Pt]) -> f64 {
    let n = poly.len();
    (0..n)
        .map(|i| {
            let (p, q) = (poly[i], poly[(i + 1) % n]);
            p[0] * q[1] - q[0] * p[1]
        })
        .sum::<f64>()
        / 2.0
}

/// Cross product of `(b - a)` and `(p - a)`: positive when `p` is left of
/// the directed line `a -> b`.
fn cross(a: Pt, b: Pt, p: Pt) -> f64 {
    (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
}

/// Area of the intersection of two convex counter-clockwise polygons, by
/// clipping `subject` against every edge of `clip` (Sutherland-Hodgman).
fn convex_intersection_area(subject: &[Pt], clip: &[Pt]) -> f64 {
    let mut poly: Vec<Pt> = subject.to_vec();
    for i in 0..clip.len() {
        if poly.is_empty() {
            return 0.0;
        }
        let (a, b) = (clip[i], clip[(i + 1) % clip.len()]);
        let input = std::mem::take(&mut poly);
        for j in 0..input.len() {
            let (p, q) = (input[j], input[(j + 1) % input.len()]);
            let (dp, dq) = (cross(a, b, p), cross(a, b, q));
            if dp >= 0.0 {
                poly.push(p);
            }
            if (dp >= 0.0) != (dq >= 0.0) {
                let t = dp / (dp - dq);
                poly.push([p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])]);
            }
        }
    }
    if poly.len() < 3 {
        return 0.0;
    }
    signed_area(&poly).max(0.0)
}

/// Area of the convex hull of a point set (Andrew's monotone chain).
fn convex_hull_area(points: &[Pt]) -> f64 {
    let mut pts = points.to_vec();
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    pts.dedup();
    if pts.len() < 3 {
        return 0.0;
    }
    let mut hull = half_hull(pts.iter());
    hull.extend(half_hull(pts.iter().rev()));
    signed_area(&hull).max(0.0)
}

/// One chain of the monotone-chain hull over sorted points, without its
/// last point (which starts the other chain).
fn half_hull<'a>(points: impl Iterator<Item = &'a Pt>) -> Vec<Pt> {
    let mut chain: Vec<Pt> = Vec::new();
    for &p in points {
        while chain.len() >= 2 && cross(chain[chain.len() - 2], chain[chain.len() - 1], p) <= 0.0 {
            chain.pop();
        }
        chain.push(p);
    }
    chain.pop();
    chain
}

/// BEV (footprint) intersection area of two valid boxes.
fn bev_intersection(a: &Box3d, b: &Box3d) -> f64 {
    if a.l * a.w <= 0.0 || b.l * b.w <= 0.0 {
        return 0.0; // a segment or a point footprint covers no area
    }
    convex_intersection_area(&footprint(a), &footprint(b))
}

/// Vertical overlap of `[y - h, y]` ranges (0 when disjoint).
fn overlap_height(a: &Box3d, b: &Box3d) -> f64 {
    (a.y.min(b.y) - (a.y - a.h).max(b.y - b.h)).max(0.0)
}

/// Intersection volume and union volume of two valid boxes.
fn intersection_union(a: &Box3d, b: &Box3d) -> (f64, f64) {
    let inter = bev_intersection(a, b) * overlap_height(a, b);
    (inter, a.volume() + b.volume() - inter)
}

fn ratio_or_zero(num: f64, den: f64) -> f64 {
    if den > 0.0 {
        (num / den).clamp(0.0, 1.0)
    } else {
        0.0
    }
}

/// Exact 3D IoU of two yaw-rotated boxes: BEV polygon intersection times
/// vertical overlap, over the union volume. 0 for invalid boxes or an empty
/// union.
pub fn iou_3d(a: &Box3d, b: &Box3d) -> f64 {
    if !(a.is_valid() && b.is_valid()) {
        return 0.0;
    }
    let (inter, union) = intersection_union(a, b);
    ratio_or_zero(inter, union)
}

/// IoU of the two boxes' BEV footprints (heights ignored). 0 for invalid
/// boxes or an empty union.
pub fn iou_bev(a: &Box3d, b: &Box3d) -> f64 {
    if !(a.is_valid() && b.is_valid()) {
        return 0.0;
    }
    let inter = bev_intersection(a, b);
    ratio_or_zero(inter, a.l * a.w + b.l * b.w - inter)
}

/// Generalised 3D IoU, as AB3DMOT (Weng et al., journal version 2022) uses
/// for association, after Rezatofighi et al. (CVPR 2019):
///
/// `GIoU = I / U - (C - U) / C`, with `I` the intersection volume (BEV
/// polygon intersection times vertical overlap), `U = V_a + V_b - I`, and
/// the enclosing volume `C` = area of the convex hull of both BEV footprints
/// times the enclosing height range `max(y_a, y_b) - min(y_a - h_a, y_b - h_b)`.
///
/// Range `(-1, 1]`. Invalid boxes give -1; `I / U` counts as 0 when `U = 0`
/// and `(C - U) / C` as 1 when `C = 0`.
pub fn giou_3d(a: &Box3d, b: &Box3d) -> f64 {
    if !(a.is_valid() && b.is_valid()) {
        return -1.0;
    }
    let (inter, union) = intersection_union(a, b);
    let iou = ratio_or_zero(inter, union);
    let mut pts = footprint(a).to_vec();
    pts.extend_from_slice(&footprint(b));
    let height = a.y.max(b.y) - (a.y - a.h).min(b.y - b.h);
    let enclosing = convex_hull_area(&pts) * height;
    let penalty = if enclosing > 0.0 {
        ((enclosing - union) / enclosing).clamp(0.0, 1.0)
    } else {
        1.0
    };
    iou - penalty
}

/// IoU of two image boxes `[x1, y1, x2, y2]`. A box with `x2 < x1` or
/// `y2 < y1` has zero area; non-finite input or an empty union gives 0.
pub fn iou_2d(a: [f64; 4], b: [f64; 4]) -> f64 {
    if a.iter().chain(b.iter()).any(|v| !v.is_finite()) {
        return 0.0;
    }
    let area = |r: [f64; 4]| (r[2] - r[0]).max(0.0) * (r[3] - r[1]).max(0.0);
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    ratio_or_zero(inter, area(a) + area(b) - inter)
}

/// Euclidean distance between the two boxes' geometric centres
/// `(x, y - h/2, z)` (AB3DMOT's `dist_3d` association metric). NaN when a
/// field is NaN.
pub fn centre_distance(a: &Box3d, b: &Box3d) -> f64 {
    let (ca, cb) = (a.centre(), b.centre());
    ((ca[0] - cb[0]).powi(2) + (ca[1] - cb[1]).powi(2) + (ca[2] - cb[2]).powi(2)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::model::wrap_theta;

    #[test]
    fn angles_outside_pi_wrap_and_inside_ones_keep_their_bits() {
        use std::f64::consts::PI;
        for v in [0.0, -0.0, 1.0, -3.0, 3.1, PI, -PI] {
            assert_eq!(wrap_angle(v).to_bits(), v.to_bits(), "{v}");
            assert_eq!(wrap_theta(v as f32).to_bits(), (v as f32).to_bits(), "{v}");
        }
        // 7 - 2 pi; 10 / 2 pi = 1.59 rounds to 2; -20 / 2 pi = -3.18 to -3.
        for (v, want) in [
            (7.0, 0.716_814_692_820_414),
            (-7.0, -0.716_814_692_820_414),
            (10.0, -2.566_370_614_359_172),
            (-20.0, -1.150_444_078_461_24),
        ] {
            assert!((wrap_angle(v) - want).abs() < 1e-12, "{v}");
            assert!((f64::from(wrap_theta(v as f32)) - want).abs() < 2e-6, "{v}");
        }
        let b = bx(1.0, 1.6, 20.0, 4.0, 1.7, 1.5, 0.4);
        let turned = Box3d {
            ry: 0.4 + 4.0 * PI,
            ..b
        };
        assert!((turned.wrapped().ry - 0.4).abs() < 1e-12);
        assert_eq!(Box3d { ry: 0.4, ..b }.wrapped(), b);
    }

    fn bx(x: f64, y: f64, z: f64, l: f64, w: f64, h: f64, ry: f64) -> Box3d {
        Box3d {
            x,
            y,
            z,
            l,
            w,
            h,
            ry,
        }
    }

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-9, "{a} != {b}");
    }

    #[test]
    fn corners_axis_aligned_and_rotated() {
        // l = 4 along x, w = 2 along z, h = 1.5, bottom centre (1, 2, 10).
        let b = bx(1.0, 2.0, 10.0, 4.0, 2.0, 1.5, 0.0);
        let c = corners(&b);
        let want = [
            [3.0, 2.0, 11.0],
            [3.0, 2.0, 9.0],
            [-1.0, 2.0, 9.0],
            [-1.0, 2.0, 11.0],
            [3.0, 0.5, 11.0],
            [3.0, 0.5, 9.0],
            [-1.0, 0.5, 9.0],
            [-1.0, 0.5, 11.0],
        ];
        for k in 0..8 {
            for d in 0..3 {
                close(c[k][d], want[k][d]);
            }
        }
        // ry = pi/2: R_y maps object (x, z) = (ox, oz) to (oz, -ox), so the
        // length now runs along camera -z/+z and the width along x.
        let r = bx(0.0, 0.0, 0.0, 4.0, 2.0, 1.0, std::f64::consts::FRAC_PI_2);
        let c = corners(&r);
        // corner 0: object (2, 0, 1) -> (1, 0, -2)
        close(c[0][0], 1.0);
        close(c[0][1], 0.0);
        close(c[0][2], -2.0);
        // corner 6: object (-2, -1, -1) -> (-1, -1, 2)
        close(c[6][0], -1.0);
        close(c[6][1], -1.0);
        close(c[6][2], 2.0);
    }

    #[test]
    fn projection_pinhole_by_hand() {
        // f = 100, principal point (50, 40), no offset.
        let p2 = [
            [100.0, 0.0, 50.0, 0.0],
            [0.0, 100.0, 40.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ];
        // Box spanning x in [-1, 1], y in [-1, 0], z in [9, 11].
        let b = bx(0.0, 0.0, 10.0, 2.0, 2.0, 1.0, 0.0);
        let r = project_to_image(&b, &p2);
        // x1: x = -1 nearest at z = 9: 50 - 100/9; x2: 50 + 100/9;
        // y1: y = -1 at z = 9: 40 - 100/9; y2: y = 0 gives 40.
        close(r[0], 50.0 - 100.0 / 9.0);
        close(r[1], 40.0 - 100.0 / 9.0);
        close(r[2], 50.0 + 100.0 / 9.0);
        close(r[3], 40.0);
        let c = xyxy_to_cxcywh(r);
        close(c[0], 50.0);
        close(c[2], 200.0 / 9.0);
    }

    #[test]
    fn projection_clamps_depth() {
        let p2 = [
            [100.0, 0.0, 50.0, 0.0],
            [0.0, 100.0, 40.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ];
        // Corners at z = -1 and z = 1 (x in [1, 3]): the z = -1 ones are
        // divided by 0.1 instead of -1.
        let b = bx(2.0, 0.0, 0.0, 2.0, 2.0, 1.0, 0.0);
        let r = project_to_image(&b, &p2);
        // u = (100 x + 50 z) / max(z, 0.1): max at x = 3, z = -1: (300 - 50) / 0.1
        close(r[2], 2500.0);
        // min at x = 1, z = -1: (100 - 50) / 0.1 = 500, vs x = 1, z = 1: 150
        close(r[0], 150.0);
        let nan = project_to_image(&bx(f64::NAN, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0), &p2);
        assert!(nan.iter().all(|v| v.is_nan()));
    }

    #[test]
    fn identical_boxes() {
        let b = bx(3.0, 1.7, 20.0, 3.9, 1.6, 1.5, 0.7);
        close(iou_3d(&b, &b), 1.0);
        close(iou_bev(&b, &b), 1.0);
        close(giou_3d(&b, &b), 1.0);
    }

    #[test]
    fn disjoint_boxes_giou_by_hand() {
        // Two 2x2x2 axis-aligned cubes, centres x = 0 and x = 4 (gap 2).
        let a = bx(0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0);
        let b = bx(4.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0);
        close(iou_3d(&a, &b), 0.0);
        close(iou_bev(&a, &b), 0.0);
        // hull = 6 x 2 = 12, height 2 -> C = 24, U = 16: 0 - 8/24.
        close(giou_3d(&a, &b), -1.0 / 3.0);
        // Also offset vertically by 3 (gap 1): height span 5, C = 60.
        let c = bx(4.0, 3.0, 0.0, 2.0, 2.0, 2.0, 0.0);
        close(giou_3d(&a, &c), -(60.0 - 16.0) / 60.0);
    }

    #[test]
    fn rotated_ninety_degrees() {
        // 4 x 2 footprint and the same rotated by 90 degrees: a 2x2 cross.
        let a = bx(0.0, 0.0, 0.0, 4.0, 2.0, 1.0, 0.0);
        let b = bx(0.0, 0.0, 0.0, 4.0, 2.0, 1.0, std::f64::consts::FRAC_PI_2);
        // I = 4, U = 8 + 8 - 4 = 12.
        close(iou_bev(&a, &b), 4.0 / 12.0);
        close(iou_3d(&a, &b), 4.0 / 12.0);
        // Hull of the cross: 4x4 square minus four 1x1 corner triangles
        // (each 0.5) = 14; C = 14, U = 12.
        close(giou_3d(&a, &b), 4.0 / 12.0 - 2.0 / 14.0);
    }

    #[test]
    fn partial_axis_aligned_overlap() {
        // a: x [0, 4], z [0, 2], y [-2, 0]; b: x [1, 5], z [1, 3], y [-3, -1].
        let a = bx(2.0, 0.0, 1.0, 4.0, 2.0, 2.0, 0.0);
        let b = bx(3.0, -1.0, 2.0, 4.0, 2.0, 2.0, 0.0);
        // BEV: 3 x 1 = 3, union 8 + 8 - 3 = 13.
        close(iou_bev(&a, &b), 3.0 / 13.0);
        // vertical overlap [-2, -1] = 1: I = 3, U = 16 + 16 - 3 = 29.
        close(iou_3d(&a, &b), 3.0 / 29.0);
        // Hull of the two rectangles in (x, z): the 5 x 3 box minus the
        // triangles at (0,3)-corner and (5,0)-corner, each 1*1/2 -> 14;
        // height span [-3, 0] = 3 -> C = 42.
        close(giou_3d(&a, &b), 3.0 / 29.0 - (42.0 - 29.0) / 42.0);
        // Symmetric.
        close(giou_3d(&b, &a), giou_3d(&a, &b));
    }

    #[test]
    fn forty_five_degree_octagon() {
        // A 2x2 square and the same rotated 45 degrees: regular octagon of
        // area 8 (sqrt(2) - 1).
        let a = bx(0.0, 0.0, 0.0, 2.0, 2.0, 1.0, 0.0);
        let b = bx(0.0, 0.0, 0.0, 2.0, 2.0, 1.0, std::f64::consts::FRAC_PI_4);
        let oct = 8.0 * (2f64.sqrt() - 1.0);
        close(iou_bev(&a, &b), oct / (8.0 - oct));
        // Hull: the square's 4 corners (1,1)... and the diamond's 4 tips
        // (±sqrt2, 0), (0, ±sqrt2): an octagon with area
        // 8 triangles (origin, (1,1), (sqrt2,0)) = 8 * sqrt2/2 = 4 sqrt2.
        let hull = 4.0 * 2f64.sqrt();
        let u = 8.0 - oct;
        close(giou_3d(&a, &b), oct / u - (hull - u) / hull);
        // The same diamond (area 4, tips at distance sqrt2) against the
        // square x, z in [0, 2]: the overlap is the diamond's first-quadrant
        // quarter, a right triangle of area 1; union 4 + 4 - 1 = 7.
        let sq = bx(1.0, 0.0, 1.0, 2.0, 2.0, 1.0, 0.0);
        close(iou_bev(&sq, &b), 1.0 / 7.0);
    }

    #[test]
    fn vertical_only_offsets() {
        let a = bx(0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0);
        // Half a box lower (y down): overlap 1 of 2.
        let b = bx(0.0, 1.0, 0.0, 2.0, 2.0, 2.0, 0.0);
        close(iou_bev(&a, &b), 1.0);
        close(iou_3d(&a, &b), 4.0 / 12.0);
        // Enclosing: 2x2 footprint times span [-2, 1] = 12 = U -> GIoU = IoU.
        close(giou_3d(&a, &b), 4.0 / 12.0);
        // Touching vertically: IoU 0, GIoU 0 (enclosure = union).
        let c = bx(0.0, 2.0, 0.0, 2.0, 2.0, 2.0, 0.0);
        close(iou_3d(&a, &c), 0.0);
        close(giou_3d(&a, &c), 0.0);
        // Different heights, one inside the other: 2x2x1 inside 2x2x2.
        let d = bx(0.0, 0.0, 0.0, 2.0, 2.0, 1.0, 0.0);
        close(iou_3d(&a, &d), 0.5);
    }

    #[test]
    fn iou_2d_by_hand() {
        close(
            iou_2d([0.0, 0.0, 2.0, 2.0], [1.0, 1.0, 3.0, 3.0]),
            1.0 / 7.0,
        );
        close(iou_2d([0.0, 0.0, 2.0, 2.0], [0.0, 0.0, 2.0, 2.0]), 1.0);
        close(iou_2d([0.0, 0.0, 1.0, 1.0], [2.0, 2.0, 3.0, 3.0]), 0.0);
        close(iou_2d([0.0, 0.0, 4.0, 2.0], [1.0, 0.0, 2.0, 2.0]), 0.25);
        close(iou_2d([0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]), 0.0);
        close(iou_2d([f64::NAN, 0.0, 1.0, 1.0], [0.0, 0.0, 1.0, 1.0]), 0.0);
        // Inverted box has zero area.
        close(iou_2d([2.0, 2.0, 0.0, 0.0], [0.0, 0.0, 2.0, 2.0]), 0.0);
    }

    #[test]
    fn degenerate_boxes_do_not_panic() {
        let good = bx(0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0);
        let zero = bx(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        let nan = bx(0.0, f64::NAN, 0.0, 2.0, 2.0, 2.0, 0.0);
        let inf = bx(0.0, 0.0, 0.0, f64::INFINITY, 2.0, 2.0, 0.0);
        let neg = bx(0.0, 0.0, 0.0, -2.0, 2.0, 2.0, 0.0);
        close(iou_3d(&zero, &zero), 0.0);
        close(giou_3d(&zero, &zero), -1.0);
        close(iou_bev(&zero, &zero), 0.0);
        close(iou_3d(&good, &zero), 0.0);
        // Zero-size box at the centre of `good`: enclosure = `good`, U = 8.
        close(giou_3d(&good, &zero), 0.0);
        for bad in [nan, inf, neg] {
            close(iou_3d(&good, &bad), 0.0);
            close(iou_bev(&bad, &good), 0.0);
            close(giou_3d(&good, &bad), -1.0);
        }
        assert!(centre_distance(&good, &nan).is_nan());
    }

    #[test]
    fn centre_distance_by_hand() {
        let a = bx(0.0, 0.0, 0.0, 1.0, 1.0, 2.0, 0.0); // centre (0, -1, 0)
        let b = bx(3.0, 0.0, 4.0, 1.0, 1.0, 4.0, 1.0); // centre (3, -2, 4)
        close(centre_distance(&a, &b), 26f64.sqrt());
    }
}
