//! Writing records: the little-endian encoder of the format's values, the
//! streaming [`RecordWriter`], and [`encode_output`] / [`OutputHasher`],
//! whose bytes define when two outputs are equal.

use super::{len32, OutputFrame, RecordedFrame, RunSettings, END_TAG, FRAME_TAG, MAGIC, VERSION};
use crate::config::Config;
use crate::io::sha256::{self, Sha256};
use crate::pipeline::geometry::Box3d;

#[derive(Default)]
struct Enc(Vec<u8>);

impl Enc {
    fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
    fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    /// A length or index; they fit u32 by construction (checked by callers
    /// through [`len32`]).
    fn len(&mut self, v: usize) {
        self.u32(len32(v));
    }
    fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f32(&mut self, v: f32) {
        self.u32(v.to_bits());
    }
    fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }
    fn f64s(&mut self, v: &[f64]) {
        v.iter().for_each(|&x| self.f64(x));
    }
    fn opt_f32(&mut self, v: Option<f32>) {
        match v {
            Some(x) => {
                self.u8(1);
                self.f32(x);
            }
            None => self.u8(0),
        }
    }
    fn bytes(&mut self, v: &[u8]) {
        self.len(v.len());
        self.0.extend_from_slice(v);
    }
    fn box3d(&mut self, b: &Box3d) {
        self.f64s(&[b.x, b.y, b.z, b.l, b.w, b.h, b.ry]);
    }
    fn opt_box2d(&mut self, b: &Option<[f64; 4]>) {
        match b {
            Some(b) => {
                self.u8(1);
                self.f64s(b);
            }
            None => self.u8(0),
        }
    }
}

fn encode_config(e: &mut Enc, c: &Config) {
    e.len(c.history);
    e.f32(c.lambda_threshold);
    e.opt_f32(c.score_threshold);
    e.opt_f32(c.edge_gate_m);
    e.f32(c.affinity_threshold);
    e.u32(c.min_hits);
    e.u32(c.max_age);
    e.len(c.crop_size);
    e.len(c.num_points);
    e.u8(c.selection_gates as u8);
    e.u8(c.report_score as u8);
}

fn encode_input(e: &mut Enc, input: &RecordedFrame) {
    e.len(input.detections.len());
    for d in &input.detections {
        e.box3d(&d.box3d);
        e.f64(d.score);
        e.opt_box2d(&d.bbox2d);
    }
    match &input.calib {
        Some(c) => {
            e.u8(1);
            c.p2.iter().for_each(|r| e.f64s(r));
            c.r0_rect.iter().for_each(|r| e.f64s(r));
            c.tr_velo_to_cam.iter().for_each(|r| e.f64s(r));
        }
        None => e.u8(0),
    }
    match &input.image {
        Some(img) => {
            e.u8(1);
            e.len(img.width);
            e.len(img.height);
            e.len(img.stride);
            e.bytes(&img.data);
        }
        None => e.u8(0),
    }
    match &input.lidar {
        Some(cloud) => {
            e.u8(1);
            e.len(cloud.points.len());
            for p in &cloud.points {
                p.iter().for_each(|&v| e.f32(v));
            }
        }
        None => e.u8(0),
    }
}

/// The bytes of one frame's output as stored (and hashed).
pub fn encode_output(output: &OutputFrame) -> Vec<u8> {
    let mut e = Enc::default();
    e.len(output.tracks.len());
    for t in &output.tracks {
        e.u64(t.id);
        e.box3d(&t.box3d);
        e.f64(t.score);
        e.opt_box2d(&t.box2d);
        e.u32(t.detection);
    }
    e.len(output.keep.len());
    output.keep.iter().for_each(|&k| e.u8(u8::from(k)));
    e.opt_f32(output.tau);
    e.len(output.lambda.len());
    output.lambda.iter().for_each(|&v| e.f32(v));
    e.len(output.tracklet_ids.len());
    output.tracklet_ids.iter().for_each(|&id| e.u64(id));
    output.affinity.iter().for_each(|&v| e.f32(v));
    e.len(output.matches.len());
    for &(id, j) in &output.matches {
        e.u64(id);
        e.u32(j);
    }
    e.0
}

fn check_output_shape(output: &OutputFrame) -> Result<(), String> {
    let expected = output.tracklet_ids.len() * output.keep.len();
    if output.affinity.len() != expected {
        return Err(format!(
            "affinity has {} values, expected tracklets x detections = {expected}",
            output.affinity.len()
        ));
    }
    Ok(())
}

/// Writes a record frame by frame to any byte sink.
pub struct RecordWriter<W: std::io::Write> {
    sink: W,
    frames: usize,
    hash: Sha256,
}

impl<W: std::io::Write> RecordWriter<W> {
    /// Writes the header and its checksum.
    pub fn new(mut sink: W, settings: &RunSettings) -> std::io::Result<Self> {
        let mut e = Enc::default();
        e.0.extend_from_slice(MAGIC);
        e.u32(VERSION);
        e.0.extend_from_slice(&settings.weights_sha256);
        e.bytes(settings.weights_path.as_bytes());
        encode_config(&mut e, &settings.config);
        let checksum = sha256::digest(&e.0);
        e.0.extend_from_slice(&checksum);
        sink.write_all(&e.0)?;
        Ok(RecordWriter {
            sink,
            frames: 0,
            hash: Sha256::new(),
        })
    }

    /// Appends one frame and its checksum.
    pub fn frame(&mut self, input: &RecordedFrame, output: &OutputFrame) -> std::io::Result<()> {
        let invalid = |m: String| std::io::Error::new(std::io::ErrorKind::InvalidInput, m);
        check_output_shape(output).map_err(invalid)?;
        if self.frames >= u32::MAX as usize {
            return Err(invalid("too many frames for one record".into()));
        }
        let mut e = Enc::default();
        e.u8(FRAME_TAG);
        e.len(self.frames);
        encode_input(&mut e, input);
        if e.0.len() > u32::MAX as usize {
            return Err(invalid("frame input too large".into()));
        }
        let out = encode_output(output);
        self.hash.update(&out);
        let mut checksum = Sha256::new();
        checksum.update(&e.0);
        checksum.update(&out);
        self.sink.write_all(&e.0)?;
        self.sink.write_all(&out)?;
        self.sink.write_all(&checksum.finish())?;
        self.frames += 1;
        Ok(())
    }

    /// Writes the end marker and returns the sink and the outputs' hash.
    pub fn finish(mut self) -> std::io::Result<(W, [u8; 32])> {
        let digest = self.hash.finish();
        let mut e = Enc::default();
        e.u8(END_TAG);
        e.len(self.frames);
        e.0.extend_from_slice(&digest);
        self.sink.write_all(&e.0)?;
        self.sink.flush()?;
        Ok((self.sink, digest))
    }
}

/// Incremental SHA-256 of outputs, the same as a record's `outputs_sha256`.
#[derive(Clone, Debug, Default)]
pub struct OutputHasher(Sha256);

impl OutputHasher {
    pub fn add(&mut self, output: &OutputFrame) {
        self.0.update(&encode_output(output));
    }
    pub fn finish(self) -> [u8; 32] {
        self.0.finish()
    }
}
