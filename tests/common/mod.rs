//! Shared test helpers: the library's synthetic models and frames
//! (`autoselect::engine::synthetic`), reading tensors of fixture files, the
//! contract's tolerance and the KITTI data location.
#![allow(dead_code)]

use safetensors::Dtype;
use std::collections::HashMap;

// Not every test binary uses the builders.
#[allow(unused_imports)]
pub use autoselect::engine::synthetic::*;

/// Tensors by name: shape and values widened to f64.
pub type TensorMap = HashMap<String, (Vec<usize>, Vec<f64>)>;

/// Every tensor of a safetensors file (F64, F32 or I64, widened to f64
/// exactly) with its shape, and the file's metadata.
pub fn read_tensors(path: &std::path::Path) -> (TensorMap, HashMap<String, String>) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let metadata = meta.metadata().clone().unwrap_or_default();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut out = HashMap::new();
    for (name, view) in st.tensors() {
        let data = view.data();
        let values: Vec<f64> = match view.dtype() {
            Dtype::F64 => data
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
                .collect(),
            Dtype::F32 => data
                .chunks_exact(4)
                .map(|b| f64::from(f32::from_le_bytes(b.try_into().unwrap())))
                .collect(),
            Dtype::I64 => data
                .chunks_exact(8)
                .map(|b| i64::from_le_bytes(b.try_into().unwrap()) as f64)
                .collect(),
            other => panic!("{name}: unexpected dtype {other:?}"),
        };
        out.insert(name, (view.shape().to_vec(), values));
    }
    (out, metadata)
}

/// The contract's tolerance `|a - b| <= 1e-4 + 1e-3 |b|`.
pub fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-4 + 1e-3 * b.abs()
}

/// The shared KITTI data at `../shared/data/kitti`; missing data fails
/// under `CI=true` and skips (None) otherwise.
pub fn kitti_root() -> Option<std::path::PathBuf> {
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti");
    if root.join("calib").is_dir() {
        return Some(root);
    }
    assert!(
        std::env::var("CI").as_deref() != Ok("true"),
        "KITTI data missing at {}",
        root.display()
    );
    eprintln!("KITTI data missing at {}: skipped", root.display());
    None
}

/// `autoselect track` over `seqmap` of `data` for `class`, results into
/// `out`; callers append the tracker and their own flags.
pub fn track_args<'a>(
    data: &'a std::path::Path,
    seqmap: &'a std::path::Path,
    class: &'a str,
    out: &'a std::path::Path,
) -> Vec<&'a str> {
    let text = |p: &'a std::path::Path| p.to_str().expect("test paths are UTF-8");
    vec![
        "track",
        "--data",
        text(data),
        "--seqmap",
        text(seqmap),
        "--class",
        class,
        "--out",
        text(out),
    ]
}

/// A fresh temporary directory, removed with everything in it when the
/// value drops, so test runs leave nothing behind in the system's temp dir.
pub struct Scratch(tempfile::TempDir);

impl Scratch {
    pub fn new() -> Self {
        Scratch(
            tempfile::Builder::new()
                .prefix("autoselect-test-")
                .tempdir()
                .expect("a temporary directory"),
        )
    }

    /// The directory itself.
    pub fn dir(&self) -> &std::path::Path {
        self.0.path()
    }

    /// A path inside the directory.
    pub fn join(&self, name: &str) -> std::path::PathBuf {
        self.0.path().join(name)
    }
}

/// A KITTI-like calibration: sequence 0000's P2, identity rectification
/// and LiDAR axes permuted into the camera's.
pub fn calibration() -> autoselect::sensor::Calib {
    use autoselect::sensor::Calib;
    Calib {
        p2: [
            [721.5377, 0.0, 609.5593, 44.85728],
            [0.0, 721.5377, 172.854, 0.2163791],
            [0.0, 0.0, 1.0, 0.002745884],
        ],
        r0_rect: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        tr_velo_to_cam: [
            [0.0, -1.0, 0.0, 0.0],
            [0.0, 0.0, -1.0, 0.0],
            [1.0, 0.0, 0.0, 0.0],
        ],
    }
}
