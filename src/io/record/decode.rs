//! Reading records: a bounds-checked decoder whose every failure names the
//! byte offset (and the frame), the header and frame checksums of version 3,
//! and [`Record::parse`].

use super::{
    OutputFrame, OutputTrack, Record, RecordError, RecordedDetection, RecordedFrame, RunSettings,
    END_TAG, FIRST_CHECKSUMMED_VERSION, FRAME_TAG, MAGIC, VERSION,
};
use crate::config::{Config, ReportScore, SelectionGates};
use crate::io::sha256::{self, Sha256};
use crate::pipeline::geometry::Box3d;
use crate::sensor::{Calib, PointCloud, RgbImage};

struct Dec<'a> {
    bytes: &'a [u8],
    pos: usize,
    frame: Option<usize>,
}

impl<'a> Dec<'a> {
    fn error(&self, offset: usize, problem: impl Into<String>) -> RecordError {
        RecordError {
            offset,
            frame: self.frame,
            problem: problem.into(),
        }
    }

    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], RecordError> {
        let rest = self.bytes.len() - self.pos;
        if n > rest {
            return Err(self.error(
                self.pos,
                format!(
                    "truncated: {what} needs {n} bytes, {rest} left (file is {} bytes)",
                    self.bytes.len()
                ),
            ));
        }
        let s = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn array<const N: usize>(&mut self, what: &str) -> Result<[u8; N], RecordError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N, what)?);
        Ok(a)
    }

    fn u8(&mut self, what: &str) -> Result<u8, RecordError> {
        Ok(self.array::<1>(what)?[0])
    }
    fn u32(&mut self, what: &str) -> Result<u32, RecordError> {
        Ok(u32::from_le_bytes(self.array(what)?))
    }
    fn u64(&mut self, what: &str) -> Result<u64, RecordError> {
        Ok(u64::from_le_bytes(self.array(what)?))
    }
    fn f32(&mut self, what: &str) -> Result<f32, RecordError> {
        Ok(f32::from_bits(self.u32(what)?))
    }
    fn f64(&mut self, what: &str) -> Result<f64, RecordError> {
        Ok(f64::from_bits(self.u64(what)?))
    }
    fn f64s<const N: usize>(&mut self, what: &str) -> Result<[f64; N], RecordError> {
        let mut a = [0.0; N];
        for v in &mut a {
            *v = self.f64(what)?;
        }
        Ok(a)
    }
    fn flag(&mut self, what: &str) -> Result<bool, RecordError> {
        let at = self.pos;
        match self.u8(what)? {
            0 => Ok(false),
            1 => Ok(true),
            v => Err(self.error(at, format!("{what}: flag byte is {v}, expected 0 or 1"))),
        }
    }
    fn opt_f32(&mut self, what: &str) -> Result<Option<f32>, RecordError> {
        if self.flag(what)? {
            Ok(Some(self.f32(what)?))
        } else {
            Ok(None)
        }
    }
    /// A count of items of `item_size` bytes each, checked against the bytes
    /// left so a corrupted count cannot make us allocate wildly.
    fn count(&mut self, what: &str, item_size: usize) -> Result<usize, RecordError> {
        let at = self.pos;
        let n = self.u32(what)? as usize;
        let rest = self.bytes.len() - self.pos;
        if n.saturating_mul(item_size) > rest {
            return Err(self.error(
                at,
                format!(
                    "{what}: count {n} needs {} bytes, {rest} left",
                    n * item_size
                ),
            ));
        }
        Ok(n)
    }
    fn bytes(&mut self, what: &str) -> Result<&'a [u8], RecordError> {
        let n = self.count(what, 1)?;
        self.take(n, what)
    }
    fn opt_box2d(&mut self, what: &str) -> Result<Option<[f64; 4]>, RecordError> {
        if self.flag(what)? {
            Ok(Some(self.f64s(what)?))
        } else {
            Ok(None)
        }
    }
    fn box3d(&mut self, what: &str) -> Result<Box3d, RecordError> {
        let [x, y, z, l, w, h, ry] = self.f64s::<7>(what)?;
        Ok(Box3d {
            x,
            y,
            z,
            l,
            w,
            h,
            ry,
        })
    }

    /// Reads the SHA-256 stored after `bytes[start..pos]` and checks it
    /// (version 3 on; nothing is stored before). A changed input, config or
    /// output that still decodes is thus reported as corruption of its
    /// header or frame, at the region's first byte.
    fn checksum(&mut self, version: u32, start: usize, what: &str) -> Result<(), RecordError> {
        if version < FIRST_CHECKSUMMED_VERSION {
            return Ok(());
        }
        let end = self.pos;
        let computed = sha256::digest(&self.bytes[start..end]);
        if self.array::<32>(&format!("{what} checksum"))? != computed {
            return Err(self.error(
                start,
                format!(
                    "the SHA-256 of the {what} (bytes {start}..{end}) does not match its checksum"
                ),
            ));
        }
        Ok(())
    }

    /// An index into `names` stored as one byte (version 2 on; 0 before).
    fn choice(&mut self, version: u32, what: &str, names: &[&str]) -> Result<usize, RecordError> {
        if version < 2 {
            return Ok(0);
        }
        let at = self.pos;
        let v = usize::from(self.u8(what)?);
        if v < names.len() {
            Ok(v)
        } else {
            Err(self.error(at, format!("{what}: {v} is not one of 0..{}", names.len())))
        }
    }

    fn config(&mut self, version: u32) -> Result<Config, RecordError> {
        Ok(Config {
            history: self.u32("config.history")? as usize,
            lambda_threshold: self.f32("config.lambda_threshold")?,
            score_threshold: self.opt_f32("config.score_threshold")?,
            edge_gate_m: self.opt_f32("config.edge_gate_m")?,
            affinity_threshold: self.f32("config.affinity_threshold")?,
            min_hits: self.u32("config.min_hits")?,
            max_age: self.u32("config.max_age")?,
            crop_size: self.u32("config.crop_size")? as usize,
            num_points: self.u32("config.num_points")? as usize,
            // `choice` returns an index within the names.
            selection_gates: SelectionGates::from_index(self.choice(
                version,
                "config.selection_gates",
                &SelectionGates::NAMES,
            )?)
            .unwrap_or_default(),
            report_score: ReportScore::from_index(self.choice(
                version,
                "config.report_score",
                &ReportScore::NAMES,
            )?)
            .unwrap_or_default(),
        })
    }

    fn input(&mut self) -> Result<RecordedFrame, RecordError> {
        let n = self.count("detection count", 8 * 8 + 1)?;
        let mut detections = Vec::with_capacity(n);
        for _ in 0..n {
            detections.push(RecordedDetection {
                box3d: self.box3d("detection box3d")?,
                score: self.f64("detection score")?,
                bbox2d: self.opt_box2d("detection bbox2d")?,
            });
        }
        let calib = if self.flag("calibration flag")? {
            let p2 = self.f64s::<12>("calibration P2")?;
            let r0 = self.f64s::<9>("calibration R0_rect")?;
            let tr = self.f64s::<12>("calibration Tr_velo_to_cam")?;
            let row4 =
                |m: &[f64; 12], i: usize| [m[4 * i], m[4 * i + 1], m[4 * i + 2], m[4 * i + 3]];
            Some(Calib {
                p2: [row4(&p2, 0), row4(&p2, 1), row4(&p2, 2)],
                r0_rect: [
                    [r0[0], r0[1], r0[2]],
                    [r0[3], r0[4], r0[5]],
                    [r0[6], r0[7], r0[8]],
                ],
                tr_velo_to_cam: [row4(&tr, 0), row4(&tr, 1), row4(&tr, 2)],
            })
        } else {
            None
        };
        let image = if self.flag("image flag")? {
            let at = self.pos;
            let width = self.u32("image width")? as usize;
            let height = self.u32("image height")? as usize;
            let stride = self.u32("image stride")? as usize;
            let data = self.bytes("image data")?.to_vec();
            let needed = height
                .checked_mul(stride)
                .filter(|_| stride >= width.saturating_mul(3));
            if needed != Some(data.len()) {
                return Err(self.error(
                    at,
                    format!(
                        "image {width}x{height} with stride {stride} does not fit its {} data bytes",
                        data.len()
                    ),
                ));
            }
            Some(RgbImage {
                width,
                height,
                stride,
                data,
            })
        } else {
            None
        };
        let lidar = if self.flag("LiDAR flag")? {
            let n = self.count("LiDAR point count", 16)?;
            let mut points = Vec::with_capacity(n);
            for _ in 0..n {
                points.push([
                    self.f32("LiDAR point")?,
                    self.f32("LiDAR point")?,
                    self.f32("LiDAR point")?,
                    self.f32("LiDAR point")?,
                ]);
            }
            Some(PointCloud { points })
        } else {
            None
        };
        Ok(RecordedFrame {
            detections,
            calib,
            image,
            lidar,
        })
    }

    fn output(&mut self) -> Result<OutputFrame, RecordError> {
        let n = self.count("track count", 8 + 8 * 8 + 1 + 4)?;
        let mut tracks = Vec::with_capacity(n);
        for _ in 0..n {
            tracks.push(OutputTrack {
                id: self.u64("track id")?,
                box3d: self.box3d("track box3d")?,
                score: self.f64("track score")?,
                box2d: self.opt_box2d("track box2d")?,
                detection: self.u32("track detection")?,
            });
        }
        let n = self.count("selection count", 1)?;
        let mut keep = Vec::with_capacity(n);
        for _ in 0..n {
            keep.push(self.flag("selection keep")?);
        }
        let tau = self.opt_f32("tau")?;
        let k = self.count("lambda count", 4)?;
        let mut lambda = Vec::with_capacity(k);
        for _ in 0..k {
            lambda.push(self.f32("lambda")?);
        }
        let m = self.count("tracklet count", 8)?;
        let mut tracklet_ids = Vec::with_capacity(m);
        for _ in 0..m {
            tracklet_ids.push(self.u64("tracklet id")?);
        }
        let at = self.pos;
        let cells = m.saturating_mul(n);
        if cells.saturating_mul(4) > self.bytes.len() - self.pos {
            return Err(self.error(at, format!("truncated: affinity of {m} x {n} does not fit")));
        }
        let mut affinity = Vec::with_capacity(cells);
        for _ in 0..cells {
            affinity.push(self.f32("affinity")?);
        }
        let k = self.count("match count", 12)?;
        let mut matches = Vec::with_capacity(k);
        for _ in 0..k {
            matches.push((self.u64("match tracklet id")?, self.u32("match detection")?));
        }
        Ok(OutputFrame {
            tracks,
            keep,
            tau,
            lambda,
            tracklet_ids,
            affinity,
            matches,
        })
    }
}

impl Record {
    /// Decodes a whole record, checking the end marker's frame count and
    /// outputs hash.
    pub fn parse(bytes: &[u8]) -> Result<Record, RecordError> {
        let mut d = Dec {
            bytes,
            pos: 0,
            frame: None,
        };
        if d.take(8, "magic")? != MAGIC {
            return Err(d.error(0, "not a record (magic is not ASRECORD)"));
        }
        let version = d.u32("version")?;
        if !(1..=VERSION).contains(&version) {
            return Err(d.error(
                8,
                format!("format version {version}, this build reads 1..={VERSION}"),
            ));
        }
        let weights_sha256 = d.array::<32>("weights SHA-256")?;
        let at = d.pos;
        let weights_path = String::from_utf8(d.bytes("weights path")?.to_vec())
            .map_err(|_| d.error(at, "weights path is not UTF-8"))?;
        let config = d.config(version)?;
        d.checksum(version, 0, "header")?;
        let settings = RunSettings {
            weights_sha256,
            weights_path,
            config,
        };
        let mut frames = Vec::new();
        let mut hash = Sha256::new();
        loop {
            let at = d.pos;
            match d.u8("frame or end tag")? {
                FRAME_TAG => {
                    d.frame = Some(frames.len());
                    let index = d.u32("frame index")? as usize;
                    if index != frames.len() {
                        return Err(d.error(
                            at + 1,
                            format!("frame index {index}, expected {}", frames.len()),
                        ));
                    }
                    let input = d.input()?;
                    let start = d.pos;
                    let output = d.output()?;
                    hash.update(&bytes[start..d.pos]);
                    d.checksum(version, at, "frame")?;
                    frames.push((input, output));
                }
                END_TAG => {
                    d.frame = None;
                    let at = d.pos;
                    let count = d.u32("frame count")? as usize;
                    if count != frames.len() {
                        return Err(d.error(
                            at,
                            format!(
                                "end marker counts {count} frames, file has {}",
                                frames.len()
                            ),
                        ));
                    }
                    let at = d.pos;
                    let outputs_sha256 = d.array::<32>("outputs SHA-256")?;
                    if outputs_sha256 != hash.finish() {
                        return Err(d.error(at, "outputs SHA-256 does not match the outputs"));
                    }
                    if d.pos != bytes.len() {
                        return Err(d.error(
                            d.pos,
                            format!(
                                "{} unexpected bytes after the end marker",
                                bytes.len() - d.pos
                            ),
                        ));
                    }
                    return Ok(Record {
                        version,
                        settings,
                        frames,
                        outputs_sha256,
                    });
                }
                tag => {
                    return Err(d.error(
                        at,
                        format!("tag byte {tag:#04x} is neither a frame ('F') nor the end ('E')"),
                    ))
                }
            }
        }
    }
}
