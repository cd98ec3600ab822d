//! After warm-up frames of the same size, `Tracker::step` allocates
//! nothing on the heap: a counting global allocator (this test binary's
//! own, which runs without the libtest harness so that no other thread
//! allocates meanwhile) counts every allocation on every thread while
//! frames are stepped.
//! The narrow model has all four branches, so crops, every network,
//! selection, GNN, matching and management are all exercised; the
//! version-2 tracking fixture adds geometric edge features on every GNN
//! layer and births gating.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;

use autoselect::pipeline::geometry::Box3d;
use autoselect::sensor::Image;
use autoselect::sensor::ObjectClass;
use autoselect::tracker::{Detection, Frame, Tracker};
use autoselect::{Config, Model};

struct Counting;

static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every method forwards to the system allocator unchanged; the
// counter beside it neither allocates nor touches the memory.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: forwards this method's own contract (a non-zero-sized
        // layout) to the system allocator.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: forwards this method's own contract (a non-zero-sized
        // layout) to the system allocator.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: `ptr` came from this allocator, that is from `System`,
        // with `layout`; the rest of the contract is forwarded.
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from this allocator, that is from `System`,
        // with `layout`.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Static cars (so tracklets persist) plus one clutter detection that moves
/// each frame; every frame has the same number of detections.
fn detections(f: usize) -> Vec<Detection> {
    let car = |x: f64, z: f64, score: f64| Detection {
        box3d: Box3d {
            x,
            y: 1.6,
            z,
            l: 4.0,
            w: 1.7,
            h: 1.5,
            ry: 0.3,
        },
        score,
        class: ObjectClass::Car,
        bbox2d: None,
    };
    vec![
        car(-5.0, 15.0, 9.0),
        car(4.0, 25.0, 7.5),
        car(0.5, 40.0, 3.0),
        car(-9.0 + (f % 5) as f64, 30.0, 1.0 + (f % 3) as f64),
    ]
}

/// The points of a scan in the LiDAR frame of `calibration()` (x forward,
/// y left, z up): a grid in front of the car.
fn scan() -> Vec<[f32; 4]> {
    let mut pts = Vec::new();
    for i in 0..40 {
        for j in 0..30 {
            pts.push([
                10.0 + i as f32,
                -12.0 + 0.8 * j as f32,
                -1.5 + 0.05 * (i % 7) as f32,
                0.5,
            ]);
        }
    }
    pts
}

fn step_frames(tracker: &mut Tracker, frames: std::ops::Range<usize>, pixels: &[u8]) -> usize {
    let calib = common::calibration();
    let points = scan();
    let dets: Vec<Vec<Detection>> = frames.clone().map(detections).collect();
    let image = Image::new(1242, 375, 3 * 1242, pixels).unwrap();
    let frames: Vec<Frame> = dets
        .iter()
        .map(|d| Frame {
            detections: d,
            calibration: Some(&calib),
            image: Some(image),
            scan: Some(&points),
        })
        .collect();
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    COUNTING.store(true, Ordering::SeqCst);
    let mut reported = 0;
    for frame in &frames {
        reported += tracker.step(frame).unwrap().tracks().len();
    }
    COUNTING.store(false, Ordering::SeqCst);
    assert!(reported > 0, "the scene reports tracks");
    ALLOCATIONS.load(Ordering::SeqCst) - before
}

fn narrow_tracker() -> Tracker {
    let bytes = common::model_bytes(&common::Spec::narrow(), 5);
    let model = Arc::new(Model::from_bytes(bytes, "narrow").unwrap());
    let config = Config {
        crop_size: 32,
        num_points: 32,
        ..model.config().clone()
    };
    Tracker::with_config(model, config).unwrap()
}

/// Contract v2: `g_ij` on both GNN layers, `selection_gates = births`.
fn v2_tracker() -> Tracker {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/tracking/v2_motion_frame_births/weights.safetensors");
    let model = Arc::new(Model::load(path).unwrap());
    assert!(model.gnn_geometry_layers().iter().all(|&g| g));
    Tracker::new(model).unwrap()
}

fn pixels() -> Vec<u8> {
    (0..1242 * 375 * 3).map(|k| (k * 31 % 251) as u8).collect()
}

/// The binary's own `main` (`harness = false` in Cargo.toml): the counter
/// sees every thread, so no test harness may run beside it. The pools live
/// to the end, so no pool's threads are shutting down while counting.
fn main() {
    let pools: Vec<rayon::ThreadPool> = [1, 2, 3]
        .map(|threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
        })
        .into();
    for make in [narrow_tracker, v2_tracker] {
        step_allocates_nothing_in_steady_state(&pools, make);
        smaller_frames_allocate_nothing_after_larger_ones(&pools[1], make);
    }
    println!("steady_state_alloc: ok");
}

fn step_allocates_nothing_in_steady_state(pools: &[rayon::ThreadPool], make: fn() -> Tracker) {
    let pixels = pixels();
    // Stepped from inside pools (the caller is a worker thread): nothing.
    // The engine's own allocations would repeat in every window; rayon's
    // scheduler (crossbeam's epoch-deferred deque buffers) may, rarely and
    // at random under load, allocate once. So every window is measured, one
    // must be clean and the noise stays within one allocation per window.
    for pool in pools {
        let threads = pool.current_num_threads();
        let mut tracker = make();
        let windows: Vec<usize> = pool.install(|| {
            // Warm-up: the scene repeats every 15 frames.
            step_frames(&mut tracker, 0..30, &pixels);
            (1..4)
                .map(|w| step_frames(&mut tracker, 30 * w..30 * (w + 1), &pixels))
                .collect()
        });
        assert!(
            windows.contains(&0) && windows.iter().all(|&a| a <= 1),
            "steady-state steps allocated {windows:?} times in three 30-frame windows ({threads}-thread pool)"
        );
    }
    // Stepped from outside the global pool: each parallel region is
    // injected into rayon's queue, which allocates one block per 63 jobs
    // (about 8 regions a frame here), so fewer than one allocation in four
    // frames, and none of them the engine's.
    let mut tracker = make();
    step_frames(&mut tracker, 0..30, &pixels);
    let allocations = step_frames(&mut tracker, 30..90, &pixels);
    assert!(
        allocations <= 60 / 4,
        "steady-state steps from outside the pool allocated {allocations} times in 60 frames"
    );
}

/// Frames that vary (detections dropped and moved at random, so the kept
/// count, the matches and the births vary) allocate nothing once a frame
/// with at least as many tracklets and at least as many detections has
/// been stepped.
fn smaller_frames_allocate_nothing_after_larger_ones(
    pool: &rayon::ThreadPool,
    make: fn() -> Tracker,
) {
    let pixels = pixels();
    let image = Image::new(1242, 375, 3 * 1242, &pixels).unwrap();
    let calib = common::calibration();
    let points = scan();
    let mut tracker = make();
    let mut rng = common::Rng::new(77);
    let mut seen: Vec<(usize, usize)> = Vec::new();
    let mut checked = 0;
    let mut noisy = Vec::new();
    pool.install(|| {
        for f in 0..120 {
            let mut dets: Vec<Detection> = detections(f)
                .into_iter()
                .filter(|_| rng.uniform_f32(0.0, 1.0) < 0.75)
                .collect();
            for d in &mut dets {
                d.box3d.x += f64::from(rng.uniform_f32(-0.5, 0.5));
                d.score += f64::from(rng.uniform_f32(-2.0, 2.0));
            }
            let frame = Frame {
                detections: &dets,
                calibration: Some(&calib),
                image: Some(image),
                scan: Some(&points),
            };
            let (m, n) = (tracker.tracklets().len(), dets.len());
            let before = ALLOCATIONS.load(Ordering::SeqCst);
            COUNTING.store(true, Ordering::SeqCst);
            tracker.step(&frame).unwrap();
            COUNTING.store(false, Ordering::SeqCst);
            let allocations = ALLOCATIONS.load(Ordering::SeqCst) - before;
            if seen.iter().any(|&(pm, pn)| m <= pm && n <= pn) {
                checked += 1;
                if allocations > 0 {
                    noisy.push((f, allocations));
                }
            }
            seen.push((m, n));
        }
    });
    // As above: scheduler noise is rare single allocations, the engine's
    // would show in most frames.
    assert!(
        noisy.len() <= 2 && noisy.iter().all(|&(_, a)| a == 1),
        "frames within the sizes seen allocated: {noisy:?}"
    );
    assert!(
        checked > 60,
        "only {checked} frames were within the sizes seen"
    );
}
