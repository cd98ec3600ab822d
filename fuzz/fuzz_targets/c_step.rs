//! The C step entry with arbitrary (but contract-valid: pointers match
//! their lengths) frame and output structs: a status, never a panic or
//! abort across the boundary.
#![no_main]

use std::sync::OnceLock;

use autoselect::ffi::*;
use libfuzzer_sys::fuzz_target;

static WEIGHTS: &[u8] = include_bytes!("../../weights/car_frame.safetensors");

struct Handle(*mut autoselect_tracker);
// SAFETY: the C API's handles may be used from any thread.
unsafe impl Send for Handle {}
unsafe impl Sync for Handle {}

fn tracker() -> *mut autoselect_tracker {
    static TRACKER: OnceLock<Handle> = OnceLock::new();
    TRACKER
        .get_or_init(|| {
            let mut out = std::ptr::null_mut();
            // SAFETY: valid buffer, NULL config, writable out.
            let status = unsafe {
                autoselect_tracker_new_from_memory(
                    WEIGHTS.as_ptr(),
                    WEIGHTS.len(),
                    std::ptr::null(),
                    &mut out,
                )
            };
            assert_eq!(status, autoselect_status::AUTOSELECT_OK);
            Handle(out)
        })
        .0
}

/// Reads little-endian values off the fuzz input, zeros when it runs out.
struct Bytes<'a>(&'a [u8]);

impl Bytes<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut a = [0u8; N];
        let n = N.min(self.0.len());
        a[..n].copy_from_slice(&self.0[..n]);
        self.0 = &self.0[n..];
        a
    }
    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take())
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
    fn small(&mut self, max: usize) -> usize {
        usize::from(u16::from_le_bytes(self.take())) % (max + 1)
    }
}

fuzz_target!(|data: &[u8]| {
    let mut b = Bytes(data);
    let flags = b.u8();
    let n = b.small(24);
    let detections: Vec<autoselect_detection> = (0..n)
        .map(|_| autoselect_detection {
            box3d: autoselect_box3d {
                x: b.f64(),
                y: b.f64(),
                z: b.f64(),
                l: b.f64(),
                w: b.f64(),
                h: b.f64(),
                ry: b.f64(),
            },
            score: b.f64(),
            has_bbox2d: b.u8(),
            bbox2d: [b.f64(), b.f64(), b.f64(), b.f64()],
        })
        .collect();
    let mut calib = autoselect_calib {
        p2: [0.0; 12],
        r0_rect: [0.0; 9],
        tr_velo_to_cam: [0.0; 12],
    };
    for v in calib.p2.iter_mut().chain(&mut calib.r0_rect).chain(&mut calib.tr_velo_to_cam) {
        *v = b.f64();
    }
    let (width, height) = (b.small(16), b.small(16));
    let stride = 3 * width + b.small(4);
    let pixels = vec![b.u8(); stride * height];
    let image = autoselect_image {
        data: pixels.as_ptr(),
        width,
        height,
        stride,
    };
    let points: Vec<f32> = (0..4 * b.small(16)).map(|_| b.f32()).collect();
    let lidar = autoselect_lidar {
        points: points.as_ptr(),
        num_points: points.len() / 4,
    };
    let frame = autoselect_frame {
        detections: if flags & 1 != 0 { std::ptr::null() } else { detections.as_ptr() },
        num_detections: n,
        calib: if flags & 2 != 0 { std::ptr::null() } else { &calib },
        image: if flags & 4 != 0 { std::ptr::null() } else { &image },
        lidar: if flags & 8 != 0 { std::ptr::null() } else { &lidar },
    };
    let capacity = b.small(32);
    let mut tracks = vec![
        autoselect_track {
            id: 0,
            box3d: autoselect_box3d { x: 0.0, y: 0.0, z: 0.0, l: 0.0, w: 0.0, h: 0.0, ry: 0.0 },
            score: 0.0,
            has_box2d: 0,
            box2d: [0.0; 4],
            detection: 0,
        };
        capacity
    ];
    let output = std::mem::MaybeUninit::<autoselect_output>::zeroed();
    // SAFETY: all-zero is a valid output (NULL arrays, zero capacities);
    // the tracks array then holds its capacity.
    let mut output = unsafe { output.assume_init() };
    output.tracks = tracks.as_mut_ptr();
    output.tracks_capacity = capacity;
    let out: *mut autoselect_output = if flags & 16 != 0 { std::ptr::null_mut() } else { &mut output };
    // SAFETY: every pointer is NULL or holds its stated length.
    let _ = unsafe { autoselect_tracker_step(tracker(), &frame, out) };
});
