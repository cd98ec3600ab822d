//! What the sensors give the tracker, independent of any file format: the
//! object classes, camera calibration, RGB images (owned and borrowed) and
//! LiDAR scans. The KITTI readers, the C API and records
//! fill these; the pipeline and the tracker only read them.

use crate::error::{Error, Result};
use crate::limits;

/// The three object classes of the 3D-MOT protocol.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ObjectClass {
    Pedestrian,
    Car,
    Cyclist,
}

impl ObjectClass {
    /// All classes, in the order of the detection files' type codes.
    pub const ALL: [ObjectClass; 3] = [
        ObjectClass::Pedestrian,
        ObjectClass::Car,
        ObjectClass::Cyclist,
    ];

    /// The KITTI type word (`Car`, `Pedestrian`, `Cyclist`), also the name of
    /// the detection directory.
    pub fn kitti_name(self) -> &'static str {
        match self {
            ObjectClass::Pedestrian => "Pedestrian",
            ObjectClass::Car => "Car",
            ObjectClass::Cyclist => "Cyclist",
        }
    }

    /// The detection files' numeric type code (1 Pedestrian, 2 Car, 3 Cyclist).
    pub fn detection_code(self) -> u8 {
        match self {
            ObjectClass::Pedestrian => 1,
            ObjectClass::Car => 2,
            ObjectClass::Cyclist => 3,
        }
    }

    /// Class of a detection file type code.
    pub fn from_detection_code(code: i64) -> Option<Self> {
        match code {
            1 => Some(ObjectClass::Pedestrian),
            2 => Some(ObjectClass::Car),
            3 => Some(ObjectClass::Cyclist),
            _ => None,
        }
    }

    /// Parses a class name case-insensitively (`car`, `Car`, `PEDESTRIAN`, ...).
    pub fn parse(name: &str) -> Option<Self> {
        match name.to_ascii_lowercase().as_str() {
            "car" => Some(ObjectClass::Car),
            "pedestrian" => Some(ObjectClass::Pedestrian),
            "cyclist" => Some(ObjectClass::Cyclist),
            _ => None,
        }
    }
}

impl std::fmt::Display for ObjectClass {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.kitti_name())
    }
}

/// The calibration matrices the pipeline needs (all row-major).
#[derive(Clone, Debug, PartialEq)]
pub struct Calib {
    /// Projection of rectified camera coordinates onto the left colour image.
    pub p2: [[f64; 4]; 3],
    /// Rectifying rotation of the reference camera.
    pub r0_rect: [[f64; 3]; 3],
    /// LiDAR to (unrectified) reference camera coordinates.
    pub tr_velo_to_cam: [[f64; 4]; 3],
}

impl Calib {
    /// `R0_rect * Tr_velo_to_cam` as a 3x4 matrix: LiDAR points to rectified
    /// camera coordinates.
    pub fn velo_to_rect(&self) -> [[f64; 4]; 3] {
        let mut m = [[0.0; 4]; 3];
        for (i, row) in m.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (0..3)
                    .map(|k| self.r0_rect[i][k] * self.tr_velo_to_cam[k][j])
                    .sum();
            }
        }
        m
    }
}

/// A LiDAR scan: points `[x, y, z, reflectance]` in velodyne coordinates, in
/// file order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointCloud {
    pub points: Vec<[f32; 4]>,
}

/// An 8-bit RGB image, rows top to bottom; pixel `(x, y)` starts at byte
/// `y * stride + 3 * x` of `data`.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    /// Bytes a row (`3 * width`).
    pub stride: usize,
    pub data: Vec<u8>,
}

impl RgbImage {
    /// The RGB triple at `(x, y)`, `None` outside the image.
    pub fn pixel(&self, x: usize, y: usize) -> Option<[u8; 3]> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = y * self.stride + 3 * x;
        let p = self.data.get(i..i + 3)?;
        Some([p[0], p[1], p[2]])
    }
}

/// An RGB8 image borrowed from the caller: `height` rows of `stride` bytes,
/// each starting with `width` pixels of 3 bytes.
#[derive(Clone, Copy, Debug)]
pub struct Image<'a> {
    width: usize,
    height: usize,
    stride: usize,
    data: &'a [u8],
}

impl<'a> Image<'a> {
    /// Checks that `data` holds `height` rows of `stride >= 3 * width` bytes
    /// (the last row may stop after its pixels).
    pub fn new(width: usize, height: usize, stride: usize, data: &'a [u8]) -> Result<Self> {
        for (field, side) in [("image.width", width), ("image.height", height)] {
            limits::check_count(side, limits::MAX_IMAGE_SIDE)
                .map_err(|p| Error::input(field, p))?;
        }
        let row = width
            .checked_mul(3)
            .ok_or_else(|| Error::input("image.width", "too large"))?;
        if stride < row {
            return Err(Error::input(
                "image.stride",
                format!("{stride} bytes is less than 3 x width = {row}"),
            ));
        }
        let needed = match height {
            0 => 0,
            h => (h - 1)
                .checked_mul(stride)
                .and_then(|v| v.checked_add(row))
                .ok_or_else(|| Error::input("image.height", "too large"))?,
        };
        if data.len() < needed {
            return Err(Error::input(
                "image.data",
                format!(
                    "{} bytes, expected at least {needed} for {width} x {height} RGB8 with stride {stride}",
                    data.len()
                ),
            ));
        }
        Ok(Image {
            width,
            height,
            stride,
            data,
        })
    }

    /// A view of an image read with `kitti::read_png`.
    pub fn from_rgb(image: &'a RgbImage) -> Result<Self> {
        Self::new(image.width, image.height, image.stride, &image.data)
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    pub fn stride(&self) -> usize {
        self.stride
    }

    pub fn data(&self) -> &'a [u8] {
        self.data
    }

    /// Channel `c` of pixel `(x, y)`, scaled to `[0, 1]`.
    pub(crate) fn value(&self, x: usize, y: usize, c: usize) -> f32 {
        f32::from(self.data[y * self.stride + 3 * x + c]) / 255.0
    }
}
