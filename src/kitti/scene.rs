//! The built-in demo scene: a deterministic, seeded synthetic KITTI-like
//! sequence of cars seen from a moving ego vehicle, with ground truth in the
//! evaluator's structures ([`crate::kitti::eval::GtBox`]) and PointRCNN-like
//! detections in the trackers' structures ([`crate::kitti::Detection`]).
//!
//! World. The ego camera drives along +z at a constant speed on a straight
//! road, in KITTI rectified camera coordinates (x right, y down, z forward,
//! 10 frames a second). Cars drive in the ego lane and the lane to its right
//! (same direction), come towards the ego vehicle in the left lane, stand
//! parked along both kerbs, or turn (a yaw rate for a stretch of frames).
//! Sizes follow KITTI's Car statistics (l 3.5-4.8, w 1.5-1.9, h 1.4-1.7 m).
//! Cars are solid: a car whose path would come within 1 m of a car placed
//! before it is redrawn (place and speed; its kind of motion stays), so no
//! two boxes ever overlap, as on a real road. (Without that rule, 18 % of
//! the default scene's boxes overlapped another car: parked cars drawn
//! into one another and cars driving through each other, which no detector
//! reports and which the learned tracker, whose GNN sums over every close
//! neighbour, lost track of; see the README's demo section.)
//! Calibration is KITTI's (2011_09_26 drive, tracking sequence 0000).
//!
//! Ground truth. A car is in a frame's ground truth when its whole image box
//! lies inside the 1242 x 375 image and its bottom centre is 3-60 m ahead;
//! truncation and occlusion are 0, the ids are the car indices.
//!
//! Detector. Each visible car is missed with a probability rising with
//! distance; otherwise it is detected with noise on position (growing with
//! distance), size and heading (with an occasional flip by pi), and a score
//! around 9 falling with distance (clamped to -1..16). False positives come
//! as per-frame clutter and as short-lived "ghosts" that persist at one
//! place for a few frames; their scores are mostly low (an exponential above
//! -1) with some as high as true detections. Detections of a frame are in a
//! seeded random order; their 2D box is the projection clipped to the image.
//!
//! Everything comes from one hand-written PRNG (SplitMix64), so a seed gives
//! the same scene on every run.

use std::f64::consts::{FRAC_PI_2, PI};

use crate::engine::matching::linear_sum_assignment;
use crate::kitti::eval::{EvalFrame, EvalSequence, GtBox, TrackerBox};
use crate::kitti::{observation_angle, Detection};
use crate::pipeline::geometry::{iou_3d, project_to_image, Box3d};
use crate::sensor::{Calib, ObjectClass};

/// Image size of the KITTI colour camera in pixels.
pub const IMAGE_WIDTH: f64 = 1242.0;
pub const IMAGE_HEIGHT: f64 = 375.0;
/// Frame period in seconds (KITTI records at 10 Hz).
pub const FRAME_PERIOD: f64 = 0.1;
/// 3D IoU at which a detection counts as a true positive of a ground-truth
/// box (the 3D-MOT protocol's Car threshold).
pub const TP_IOU: f64 = 0.25;

/// The calibration of KITTI tracking sequence 0000 (2011_09_26).
pub fn kitti_calib() -> Calib {
    Calib {
        p2: [
            [7.215377e+02, 0.0, 6.095593e+02, 4.485728e+01],
            [0.0, 7.215377e+02, 1.728540e+02, 2.163791e-01],
            [0.0, 0.0, 1.0, 2.745884e-03],
        ],
        r0_rect: [
            [9.999239e-01, 9.837760e-03, -7.445048e-03],
            [-9.869795e-03, 9.999421e-01, -4.278459e-03],
            [7.402527e-03, 4.351614e-03, 9.999631e-01],
        ],
        tr_velo_to_cam: [
            [7.533745e-03, -9.999714e-01, -6.166020e-04, -4.069766e-03],
            [1.480249e-02, 7.280733e-04, -9.998902e-01, -7.631618e-02],
            [9.998621e-01, 7.523790e-03, 1.480755e-02, -2.717806e-01],
        ],
    }
}

pub use crate::engine::synthetic::Rng;

/// The scene's distributions over the engine's generator.
impl Rng {
    /// Uniform in `[0, 1)` with 53 random bits.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    pub fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }

    /// Standard normal (Box-Muller, one value per call).
    pub fn normal(&mut self) -> f64 {
        let u = 1.0 - self.unit(); // (0, 1]
        let v = self.unit();
        (-2.0 * u.ln()).sqrt() * (2.0 * PI * v).cos()
    }

    /// Exponential with the given mean.
    pub fn exponential(&mut self, mean: f64) -> f64 {
        -mean * (1.0 - self.unit()).ln()
    }

    /// Poisson with a small mean (Knuth's product method).
    pub fn poisson(&mut self, mean: f64) -> usize {
        let limit = (-mean).exp();
        let mut k = 0;
        let mut p = self.unit();
        while p > limit && k < 1000 {
            k += 1;
            p *= self.unit();
        }
        k
    }

    /// Index in `0..n` (`n > 0`).
    pub fn below(&mut self, n: usize) -> usize {
        ((self.unit() * n as f64) as usize).min(n.saturating_sub(1))
    }
}

/// Settings of the generator. [`SceneConfig::default`] is the demo's scene.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneConfig {
    pub seed: u64,
    pub frames: usize,
    /// Cars placed along the road (not all are visible at once).
    pub cars: usize,
    /// Ego speed in m/s.
    pub ego_speed: f64,
    /// Mean clutter false positives a frame.
    pub clutter_rate: f64,
    /// Probability that a frame starts a persistent ghost.
    pub ghost_rate: f64,
    /// Miss probability at 0 m; it rises linearly to twice this at 60 m.
    pub miss_rate: f64,
}

impl Default for SceneConfig {
    fn default() -> Self {
        SceneConfig {
            seed: 2020,
            frames: 200,
            cars: 24,
            ego_speed: 6.0,
            clutter_rate: 2.5,
            ghost_rate: 0.15,
            miss_rate: 0.08,
        }
    }
}

/// How a car moves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Motion {
    Straight,
    Oncoming,
    Parked,
    Turning,
}

/// One car of the world, in world coordinates (the camera frame at time 0).
#[derive(Clone, Debug)]
struct Car {
    motion: Motion,
    l: f64,
    w: f64,
    h: f64,
    x: f64,
    y: f64,
    z: f64,
    ry: f64,
    speed: f64,
    /// Yaw rate (rad/s) and the frames `[start, end)` it applies in.
    yaw_rate: f64,
    turn: (usize, usize),
}

impl Motion {
    /// 40 % straight, 20 % oncoming, 30 % parked, 10 % turning.
    fn sample(rng: &mut Rng) -> Motion {
        match rng.below(10) {
            0..=3 => Motion::Straight,
            4..=5 => Motion::Oncoming,
            6..=8 => Motion::Parked,
            _ => Motion::Turning,
        }
    }
}

impl Car {
    /// A car of the given motion with a random size, place and speed.
    fn sample(motion: Motion, rng: &mut Rng, config: &SceneConfig) -> Car {
        let l = rng.uniform(3.5, 4.8);
        let w = rng.uniform(1.5, 1.9);
        let h = rng.uniform(1.4, 1.7);
        let y = 1.65 + 0.05 * rng.normal();
        // The road ahead over the whole run, plus some start margin.
        let travel = config.ego_speed * config.frames as f64 * FRAME_PERIOD;
        let (x, z, ry, speed) = match motion {
            Motion::Straight | Motion::Turning => {
                let lane = if rng.chance(0.5) { 0.0 } else { 3.6 };
                let z = rng.uniform(5.0, 40.0 + travel * 0.5);
                let speed = config.ego_speed + rng.uniform(-3.0, 4.0);
                (lane + 0.2 * rng.normal(), z, -FRAC_PI_2, speed.max(1.0))
            }
            Motion::Oncoming => {
                let z = rng.uniform(30.0, 60.0 + travel * 1.5);
                (
                    -3.6 + 0.2 * rng.normal(),
                    z,
                    FRAC_PI_2,
                    rng.uniform(6.0, 12.0),
                )
            }
            Motion::Parked => {
                let side = if rng.chance(0.5) { -6.8 } else { 6.8 };
                let z = rng.uniform(5.0, 60.0 + travel);
                let flip = if rng.chance(0.7) { 0.0 } else { PI };
                (side, z, -FRAC_PI_2 + flip + 0.05 * rng.normal(), 0.0)
            }
        };
        let (yaw_rate, turn) = if motion == Motion::Turning {
            let start = rng.below(config.frames.max(1));
            let length = 15 + rng.below(25);
            let sign = if rng.chance(0.5) { 1.0 } else { -1.0 };
            (sign * rng.uniform(0.15, 0.35), (start, start + length))
        } else {
            (0.0, (0, 0))
        };
        Car {
            motion,
            l,
            w,
            h,
            x,
            y,
            z,
            ry,
            speed,
            yaw_rate,
            turn,
        }
    }

    /// The car's box in world coordinates in each of `frames` frames.
    fn path(&self, frames: usize) -> Vec<Box3d> {
        let mut car = self.clone();
        (0..frames)
            .map(|f| {
                let b = Box3d {
                    x: car.x,
                    y: car.y,
                    z: car.z,
                    l: car.l,
                    w: car.w,
                    h: car.h,
                    ry: car.ry,
                };
                car.advance(f);
                b
            })
            .collect()
    }

    /// Advances one frame (frame index `f` to `f + 1`).
    fn advance(&mut self, f: usize) {
        if self.motion == Motion::Parked {
            return;
        }
        if (self.turn.0..self.turn.1).contains(&f) {
            self.ry += self.yaw_rate * FRAME_PERIOD;
        }
        // Heading theta moves along the object's x axis: (cos, -sin) in (x, z).
        let (s, c) = self.ry.sin_cos();
        self.x += self.speed * FRAME_PERIOD * c;
        self.z -= self.speed * FRAME_PERIOD * s;
    }
}

/// One frame of the scene.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SceneFrame {
    /// Detections in the detector's (shuffled) order, all of class Car.
    pub detections: Vec<Detection>,
    /// Ground truth of the frame, ids ascending.
    pub gt: Vec<GtBox>,
    /// For each detection, the car it was generated from (`None`: a false
    /// positive). The selection statistics do not use this; they match
    /// detections to ground truth by 3D IoU ([`true_positives`]).
    pub source: Vec<Option<i64>>,
}

/// A generated scene.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    pub name: String,
    pub calib: Calib,
    pub frames: Vec<SceneFrame>,
}

fn wrap(a: f64) -> f64 {
    a - 2.0 * PI * ((a + PI) / (2.0 * PI)).floor()
}

fn inside_image(b: &[f64; 4]) -> bool {
    b.iter().all(|v| v.is_finite())
        && b[0] >= 0.0
        && b[1] >= 0.0
        && b[2] <= IMAGE_WIDTH - 1.0
        && b[3] <= IMAGE_HEIGHT - 1.0
}

fn clip_to_image(b: [f64; 4]) -> [f64; 4] {
    [
        b[0].clamp(0.0, IMAGE_WIDTH - 1.0),
        b[1].clamp(0.0, IMAGE_HEIGHT - 1.0),
        b[2].clamp(0.0, IMAGE_WIDTH - 1.0),
        b[3].clamp(0.0, IMAGE_HEIGHT - 1.0),
    ]
}

/// A detection record of the scene (class Car, line 0).
fn detection(frame: u32, box3d: Box3d, score: f64, calib: &Calib) -> Detection {
    Detection {
        frame,
        class: ObjectClass::Car,
        bbox2d: clip_to_image(project_to_image(&box3d, &calib.p2)),
        score,
        box3d,
        alpha: observation_angle(&box3d),
        line: 0,
    }
}

/// Metres two cars always keep between them (their footprints grown by
/// half of it on every side never overlap): parked cars stand at least
/// this far apart bumper to bumper, and no car drives through another.
const CLEARANCE: f64 = 1.0;

/// Draws of a car before it is left out of the scene because every one
/// of them would touch a car already placed.
const CAR_ATTEMPTS: usize = 64;

/// Whether two cars' paths (boxes frame by frame) ever come within
/// [`CLEARANCE`] of each other.
fn paths_touch(a: &[Box3d], b: &[Box3d]) -> bool {
    // Footprints only: the same height and ground for both.
    let footprint = |b: &Box3d| Box3d {
        y: 0.0,
        h: 1.0,
        l: b.l + CLEARANCE,
        w: b.w + CLEARANCE,
        ..*b
    };
    a.iter().zip(b).any(|(p, q)| {
        let reach = 0.5 * (p.l.hypot(p.w) + q.l.hypot(q.w)) + CLEARANCE;
        (p.x - q.x).hypot(p.z - q.z) < reach && iou_3d(&footprint(p), &footprint(q)) > 0.0
    })
}

/// The scene's cars, each with its motion and its world box frame by
/// frame: the motions are drawn first, then each car's size, place and
/// speed, redrawn up to [`CAR_ATTEMPTS`] times until its path keeps clear
/// of every car placed before it (else the car is left out).
fn place_cars(config: &SceneConfig, rng: &mut Rng) -> Vec<(Motion, Vec<Box3d>)> {
    let motions: Vec<Motion> = (0..config.cars).map(|_| Motion::sample(rng)).collect();
    let mut placed: Vec<(Motion, Vec<Box3d>)> = Vec::with_capacity(config.cars);
    for motion in motions {
        let fitting = (0..CAR_ATTEMPTS).find_map(|_| {
            let path = Car::sample(motion, rng, config).path(config.frames);
            let clear = placed.iter().all(|(_, other)| !paths_touch(&path, other));
            clear.then_some((motion, path))
        });
        placed.extend(fitting);
    }
    placed
}

/// A car-sized box at a random visible place (for false positives).
fn clutter_box(rng: &mut Rng) -> Box3d {
    let z = rng.uniform(6.0, 55.0);
    let half = 0.35 * z; // roughly the camera's horizontal field of view
    Box3d {
        x: rng.uniform(-half, half).clamp(-12.0, 12.0),
        y: 1.65 + 0.1 * rng.normal(),
        z,
        l: rng.uniform(3.0, 5.0),
        w: rng.uniform(1.4, 2.0),
        h: rng.uniform(1.3, 1.8),
        ry: rng.uniform(-PI, PI),
    }
}

/// A false positive's score: mostly low, some as high as true ones.
fn fp_score(rng: &mut Rng) -> f64 {
    let s = if rng.chance(0.85) {
        -1.0 + rng.exponential(1.5)
    } else {
        rng.uniform(2.0, 10.0)
    };
    s.clamp(-1.0, 16.0)
}

impl Scene {
    /// Generates the scene of `config` (the same scene for the same config).
    pub fn generate(config: &SceneConfig) -> Scene {
        let calib = kitti_calib();
        let mut rng = Rng::new(config.seed);
        let paths: Vec<Vec<Box3d>> = place_cars(config, &mut rng)
            .into_iter()
            .map(|(_, path)| path)
            .collect();
        // Ghosts: (box, frames left).
        let mut ghosts: Vec<(Box3d, usize)> = Vec::new();
        let mut frames = Vec::with_capacity(config.frames);
        for f in 0..config.frames {
            let ego_z = config.ego_speed * FRAME_PERIOD * f as f64;
            let frame = f as u32;
            let mut gt = Vec::new();
            let mut dets: Vec<(Detection, Option<i64>)> = Vec::new();
            for (id, path) in paths.iter().enumerate() {
                let truth = Box3d {
                    z: path[f].z - ego_z,
                    ry: wrap(path[f].ry),
                    ..path[f]
                };
                let bbox2d = project_to_image(&truth, &calib.p2);
                if !(3.0..=60.0).contains(&truth.z) || !inside_image(&bbox2d) {
                    continue;
                }
                let id = id as i64;
                gt.push(GtBox {
                    track_id: id,
                    neighbour: false,
                    truncation: 0,
                    occlusion: 0,
                    bbox2d,
                    box3d: truth,
                });
                let range = truth.z / 60.0;
                if rng.chance(config.miss_rate * (1.0 + range)) {
                    continue;
                }
                let sigma = 0.05 + 0.25 * range;
                let flip = if rng.chance(0.04) { PI } else { 0.0 };
                let noisy = Box3d {
                    x: truth.x + sigma * rng.normal(),
                    y: truth.y + 0.05 * rng.normal(),
                    z: truth.z + 1.5 * sigma * rng.normal(),
                    l: (truth.l + 0.15 * rng.normal()).max(2.5),
                    w: (truth.w + 0.06 * rng.normal()).max(1.2),
                    h: (truth.h + 0.06 * rng.normal()).max(1.2),
                    ry: wrap(truth.ry + flip + 0.05 * rng.normal()),
                };
                let score = (9.5 - 6.0 * range + 2.5 * rng.normal()).clamp(-1.0, 16.0);
                dets.push((detection(frame, noisy, score, &calib), Some(id)));
            }
            for _ in 0..rng.poisson(config.clutter_rate) {
                let b = clutter_box(&mut rng);
                let score = fp_score(&mut rng);
                dets.push((detection(frame, b, score, &calib), None));
            }
            if rng.chance(config.ghost_rate) {
                ghosts.push((clutter_box(&mut rng), 3 + rng.below(8)));
            }
            for (b, _) in &ghosts {
                let jittered = Box3d {
                    x: b.x + 0.1 * rng.normal(),
                    z: b.z + 0.1 * rng.normal(),
                    ..*b
                };
                let score = fp_score(&mut rng);
                dets.push((detection(frame, jittered, score, &calib), None));
            }
            ghosts.retain_mut(|(_, left)| {
                *left -= 1;
                *left > 0
            });
            // Fisher-Yates: the detector's order carries no information.
            for i in (1..dets.len()).rev() {
                let j = rng.below(i + 1);
                dets.swap(i, j);
            }
            let (detections, source) = dets.into_iter().unzip();
            frames.push(SceneFrame {
                detections,
                gt,
                source,
            });
        }
        Scene {
            name: format!("demo-{}", config.seed),
            calib,
            frames,
        }
    }

    /// The scene with `tracker[f]` as frame f's tracker output, for
    /// [`crate::kitti::eval`]. Frames past the end of `tracker` get no boxes.
    pub fn eval_sequence(&self, mut tracker: Vec<Vec<TrackerBox>>) -> EvalSequence {
        tracker.resize_with(self.frames.len(), Vec::new);
        EvalSequence {
            name: self.name.clone(),
            frames: self
                .frames
                .iter()
                .zip(tracker)
                .map(|(f, tracker)| EvalFrame {
                    gt: f.gt.clone(),
                    dontcare: Vec::new(),
                    tracker,
                })
                .collect(),
        }
    }
}

/// Which detections are true positives: the Hungarian assignment of
/// detections to ground truth maximising the total 3D IoU, a pair counting
/// when its IoU is at least [`TP_IOU`].
pub fn true_positives(detections: &[Box3d], gt: &[GtBox]) -> Vec<bool> {
    let (n, m) = (detections.len(), gt.len());
    let iou: Vec<f64> = detections
        .iter()
        .flat_map(|d| gt.iter().map(move |g| iou_3d(d, &g.box3d)))
        .collect();
    let mut tp = vec![false; n];
    // IoUs are finite by construction (invalid boxes overlap 0), so the
    // assignment cannot fail; an error would leave everything a FP.
    if let Ok(pairs) = linear_sum_assignment(&iou, n, m, true) {
        for (i, j) in pairs {
            tp[i] = iou[i * m + j] >= TP_IOU;
        }
    }
    tp
}

/// What a detection selector kept and dropped, against ground truth.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SelectionStats {
    pub detections: usize,
    pub true_positives: usize,
    pub false_positives: usize,
    /// False positives the selector dropped.
    pub fp_removed: usize,
    /// True positives the selector dropped.
    pub tp_lost: usize,
}

impl SelectionStats {
    /// Adds one frame: `keep[j]` says whether detection j was kept.
    pub fn add_frame(&mut self, is_tp: &[bool], keep: &[bool]) {
        for (&tp, &kept) in is_tp.iter().zip(keep) {
            self.detections += 1;
            if tp {
                self.true_positives += 1;
                self.tp_lost += usize::from(!kept);
            } else {
                self.false_positives += 1;
                self.fp_removed += usize::from(!kept);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_scene_other_seed_other_scene() {
        let config = SceneConfig::default();
        let a = Scene::generate(&config);
        let b = Scene::generate(&config);
        assert_eq!(a, b);
        let c = Scene::generate(&SceneConfig {
            seed: config.seed + 1,
            ..config
        });
        assert_ne!(a.frames, c.frames);
    }

    #[test]
    fn rng_matches_splitmix64_reference() {
        // First outputs of SplitMix64 seeded with 0 (reference values of the
        // published algorithm).
        let mut rng = Rng::new(0);
        assert_eq!(rng.next_u64(), 0xe220_a839_7b1d_cdaf);
        assert_eq!(rng.next_u64(), 0x6e78_9e6a_a1b9_65f4);
        assert_eq!(rng.next_u64(), 0x06c4_5d18_8009_454f);
    }

    #[test]
    fn scene_is_plausible() {
        let scene = Scene::generate(&SceneConfig::default());
        assert_eq!(scene.frames.len(), 200);
        let (mut dets, mut fps, mut gts) = (0usize, 0usize, 0usize);
        let (mut fp_low, mut fp_high) = (0usize, 0usize);
        let mut tp_score_sum = 0.0;
        let mut ids = std::collections::BTreeSet::new();
        for (f, frame) in scene.frames.iter().enumerate() {
            assert_eq!(frame.detections.len(), frame.source.len());
            for g in &frame.gt {
                let b = &g.box3d;
                assert!(b.z >= 3.0 && b.z <= 60.0, "gt in front of the camera");
                assert!((3.5..=4.8).contains(&b.l) && (1.5..=1.9).contains(&b.w));
                assert!((1.4..=1.7).contains(&b.h));
                assert!(g.bbox2d[0] >= 0.0 && g.bbox2d[2] < IMAGE_WIDTH);
                assert_eq!((g.truncation, g.occlusion), (0, 0));
                ids.insert(g.track_id);
            }
            gts += frame.gt.len();
            for (d, src) in frame.detections.iter().zip(&frame.source) {
                assert_eq!(d.frame as usize, f);
                assert!(d.box3d.z > 0.0, "detection in front of the camera");
                assert!((-1.0..=16.0).contains(&d.score));
                assert!(d.bbox2d[0] <= d.bbox2d[2] && d.bbox2d[3] < IMAGE_HEIGHT);
                dets += 1;
                match src {
                    None => {
                        fps += 1;
                        if d.score < 2.0 {
                            fp_low += 1;
                        } else {
                            fp_high += 1;
                        }
                    }
                    Some(_) => tp_score_sum += d.score,
                }
            }
        }
        let fp_share = fps as f64 / dets as f64;
        assert!(
            (0.15..=0.5).contains(&fp_share),
            "false-positive share {fp_share}"
        );
        // FPs concentrate at low scores but not only.
        assert!(fp_low > 2 * fp_high && fp_high > 0, "{fp_low} {fp_high}");
        let tp_mean = tp_score_sum / (dets - fps) as f64;
        assert!(tp_mean > 4.0, "true detections score high: {tp_mean}");
        // A real scene: several cars a frame, many distinct cars.
        assert!(gts as f64 / 200.0 > 3.0, "{gts} gt boxes");
        assert!(ids.len() >= 12, "{} distinct cars", ids.len());
    }

    #[test]
    fn every_motion_kind_is_placed() {
        let config = SceneConfig::default();
        let placed = place_cars(&config, &mut Rng::new(config.seed));
        assert_eq!(placed.len(), config.cars, "every car found a clear path");
        for kind in [
            Motion::Straight,
            Motion::Oncoming,
            Motion::Parked,
            Motion::Turning,
        ] {
            assert!(placed.iter().any(|(m, _)| *m == kind), "{kind:?} missing");
        }
    }

    /// Cars are solid: no ground-truth box of any frame overlaps another
    /// (a detector never sees two cars in one place), over several seeds.
    #[test]
    fn no_two_cars_overlap() {
        for seed in [SceneConfig::default().seed, 1, 2, 3] {
            let scene = Scene::generate(&SceneConfig {
                seed,
                ..SceneConfig::default()
            });
            for (f, frame) in scene.frames.iter().enumerate() {
                for (i, a) in frame.gt.iter().enumerate() {
                    for b in &frame.gt[i + 1..] {
                        let iou = iou_3d(&a.box3d, &b.box3d);
                        assert_eq!(
                            iou, 0.0,
                            "seed {seed} frame {f}: cars {} and {}",
                            a.track_id, b.track_id
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn true_positives_by_3d_iou() {
        let b = Box3d {
            x: 0.0,
            y: 1.6,
            z: 20.0,
            l: 4.0,
            w: 1.8,
            h: 1.5,
            ry: 0.0,
        };
        let gt = vec![GtBox {
            track_id: 0,
            neighbour: false,
            truncation: 0,
            occlusion: 0,
            bbox2d: [0.0; 4],
            box3d: b,
        }];
        // Shifted by 1 m along the length: IoU 3/5 = 0.6; by 3 m: 1/7.
        let near = Box3d { x: 1.0, ..b };
        let far = Box3d { x: 3.0, ..b };
        assert_eq!(true_positives(&[far, near], &gt), vec![false, true]);
        // Two detections of one car: only one is a true positive.
        assert_eq!(true_positives(&[b, near], &gt), vec![true, false]);
        assert_eq!(true_positives(&[b], &[]), vec![false]);
    }

    #[test]
    fn generator_labels_mostly_agree_with_iou_matching() {
        let scene = Scene::generate(&SceneConfig::default());
        let (mut agree, mut total) = (0usize, 0usize);
        for frame in &scene.frames {
            let boxes: Vec<Box3d> = frame.detections.iter().map(|d| d.box3d).collect();
            for (tp, src) in true_positives(&boxes, &frame.gt).iter().zip(&frame.source) {
                total += 1;
                agree += usize::from(*tp == src.is_some());
            }
        }
        assert!(agree as f64 / total as f64 > 0.9, "{agree}/{total}");
    }

    #[test]
    fn selection_stats_count_kept_and_dropped() {
        let mut s = SelectionStats::default();
        s.add_frame(&[true, false, false, true], &[true, false, true, false]);
        assert_eq!(
            s,
            SelectionStats {
                detections: 4,
                true_positives: 2,
                false_positives: 2,
                fp_removed: 1,
                tp_lost: 1,
            }
        );
    }
}
