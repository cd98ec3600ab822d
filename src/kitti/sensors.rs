//! Velodyne scans (`.bin`, float32 little endian x, y, z, r) and PNG
//! images converted to RGB8.

use super::*;
use crate::limits;

/// Reads a velodyne `.bin` scan (float32 little endian x, y, z, r).
pub fn read_velodyne(path: &Path) -> Result<PointCloud, KittiError> {
    let file = std::fs::File::open(path).map_err(|e| io_err(path, "cannot open", e))?;
    // Bounded read: a scan past the point limit is refused, not loaded.
    let limit = (limits::MAX_SCAN_POINTS * 16) as u64;
    let mut bytes = Vec::new();
    std::io::Read::read_to_end(&mut std::io::Read::take(file, limit + 1), &mut bytes)
        .map_err(|e| io_err(path, "cannot read", e))?;
    parse_velodyne(&bytes, path)
}

/// Decodes the bytes of a velodyne scan; `path` is used in error messages.
pub fn parse_velodyne(bytes: &[u8], path: &Path) -> Result<PointCloud, KittiError> {
    if bytes.len() / 16 > limits::MAX_SCAN_POINTS {
        return Err(KittiError::TooLarge {
            path: path.to_path_buf(),
            what: "velodyne scan",
            limit: format!("{} points", limits::MAX_SCAN_POINTS),
        });
    }
    if bytes.len() % 16 != 0 {
        return Err(KittiError::VelodyneLength {
            path: path.to_path_buf(),
            len: bytes.len(),
        });
    }
    let points = bytes
        .chunks_exact(16)
        .map(|c| {
            let mut p = [0f32; 4];
            for (k, v) in p.iter_mut().enumerate() {
                let b = [c[4 * k], c[4 * k + 1], c[4 * k + 2], c[4 * k + 3]];
                *v = f32::from_le_bytes(b);
            }
            p
        })
        .collect();
    Ok(PointCloud { points })
}

/// Reads a PNG file as RGB8. RGB is taken as is; RGBA drops alpha; gray and
/// gray+alpha replicate the gray value; palette and low bit depths are
/// expanded; 16-bit samples are reduced to their high byte.
pub fn read_png(path: &Path) -> Result<RgbImage, KittiError> {
    let file = std::fs::File::open(path).map_err(|e| io_err(path, "cannot open", e))?;
    decode_png(BufReader::new(file), path)
}

/// Decodes a PNG stream as RGB8 (see [`read_png`]); `path` names it in errors.
pub fn decode_png<R: std::io::BufRead + std::io::Seek>(
    reader: R,
    path: &Path,
) -> Result<RgbImage, KittiError> {
    let png_err = |message: String| KittiError::Png {
        path: path.to_path_buf(),
        message,
    };
    let mut decoder = png::Decoder::new(reader);
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder.read_info().map_err(|e| png_err(e.to_string()))?;
    let (width, height) = (reader.info().width, reader.info().height);
    if [width, height]
        .iter()
        .any(|&side| side as usize > limits::MAX_IMAGE_SIDE)
    {
        return Err(KittiError::TooLarge {
            path: path.to_path_buf(),
            what: "image",
            limit: format!(
                "{0} x {0} pixels (it is {width} x {height})",
                limits::MAX_IMAGE_SIDE
            ),
        });
    }
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| png_err("image too large for this machine".into()))?;
    let mut buf = vec![0u8; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| png_err(e.to_string()))?;
    if info.bit_depth != png::BitDepth::Eight {
        return Err(png_err(format!(
            "unsupported bit depth {:?} after expansion",
            info.bit_depth
        )));
    }
    let channels = match info.color_type {
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        other => {
            return Err(png_err(format!(
                "unsupported colour type {other:?} after expansion"
            )))
        }
    };
    let width = info.width as usize;
    let height = info.height as usize;
    let line = info.line_size;
    if line == 0 || line < width * channels || buf.len() < line * height {
        return Err(png_err("decoded buffer smaller than the image".into()));
    }
    let mut data = Vec::with_capacity(width * height * 3);
    for row in buf.chunks_exact(line).take(height) {
        for px in row[..width * channels].chunks_exact(channels) {
            match channels {
                3 | 4 => data.extend_from_slice(&px[..3]),
                _ => data.extend_from_slice(&[px[0], px[0], px[0]]),
            }
        }
    }
    Ok(RgbImage {
        width,
        height,
        stride: width * 3,
        data,
    })
}
