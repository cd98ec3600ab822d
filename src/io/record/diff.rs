//! Comparing a replayed output with the recorded one: the first differing
//! field, named by its path in the output.

use std::fmt;

use super::encode::encode_output;
use super::OutputFrame;

/// The first field where a replayed output differs from the recorded one.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Divergence {
    pub field: String,
    pub expected: String,
    pub got: String,
}

impl fmt::Display for Divergence {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}: expected {}, got {}",
            self.field, self.expected, self.got
        )
    }
}

/// One value with exact (bit) equality and a readable form.
#[derive(Clone, Copy, PartialEq)]
enum Value {
    U64(u64),
    F64(u64),
    F32(u32),
    Bool(bool),
    OptF32(Option<u32>),
}

impl fmt::Display for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Value::U64(v) => write!(f, "{v}"),
            Value::F64(b) => write!(f, "{:?} (bits {b:#018x})", f64::from_bits(b)),
            Value::F32(b) => write!(f, "{:?} (bits {b:#010x})", f32::from_bits(b)),
            Value::Bool(v) => write!(f, "{v}"),
            Value::OptF32(None) => write!(f, "none"),
            Value::OptF32(Some(b)) => write!(f, "{:?} (bits {b:#010x})", f32::from_bits(b)),
        }
    }
}

fn flatten(o: &OutputFrame) -> Vec<(String, Value)> {
    let mut v = Vec::new();
    v.push(("tracks.len".to_string(), Value::U64(o.tracks.len() as u64)));
    for (k, t) in o.tracks.iter().enumerate() {
        v.push((format!("tracks[{k}].id"), Value::U64(t.id)));
        let b = &t.box3d;
        for (name, x) in [
            ("x", b.x),
            ("y", b.y),
            ("z", b.z),
            ("l", b.l),
            ("w", b.w),
            ("h", b.h),
            ("ry", b.ry),
        ] {
            v.push((format!("tracks[{k}].box3d.{name}"), Value::F64(x.to_bits())));
        }
        v.push((format!("tracks[{k}].score"), Value::F64(t.score.to_bits())));
        v.push((
            format!("tracks[{k}].box2d.present"),
            Value::Bool(t.box2d.is_some()),
        ));
        for (c, x) in t.box2d.iter().flatten().enumerate() {
            v.push((format!("tracks[{k}].box2d[{c}]"), Value::F64(x.to_bits())));
        }
        v.push((
            format!("tracks[{k}].detection"),
            Value::U64(t.detection.into()),
        ));
    }
    v.push(("selection.len".into(), Value::U64(o.keep.len() as u64)));
    for (j, &k) in o.keep.iter().enumerate() {
        v.push((format!("selection[{j}].keep"), Value::Bool(k)));
    }
    v.push(("tau".into(), Value::OptF32(o.tau.map(f32::to_bits))));
    v.push(("lambda.len".into(), Value::U64(o.lambda.len() as u64)));
    for (j, x) in o.lambda.iter().enumerate() {
        v.push((format!("lambda[{j}]"), Value::F32(x.to_bits())));
    }
    v.push((
        "tracklets.len".into(),
        Value::U64(o.tracklet_ids.len() as u64),
    ));
    for (i, &id) in o.tracklet_ids.iter().enumerate() {
        v.push((format!("tracklets[{i}].id"), Value::U64(id)));
    }
    let n = o.keep.len().max(1);
    for (c, x) in o.affinity.iter().enumerate() {
        v.push((
            format!("affinity[{}, {}]", c / n, c % n),
            Value::F32(x.to_bits()),
        ));
    }
    v.push(("matches.len".into(), Value::U64(o.matches.len() as u64)));
    for (k, &(i, j)) in o.matches.iter().enumerate() {
        v.push((format!("matches[{k}].tracklet_id"), Value::U64(i)));
        v.push((format!("matches[{k}].detection"), Value::U64(j.into())));
    }
    v
}

/// The first differing field in encoding order, `None` when the two outputs
/// are identical bit for bit.
pub fn first_divergence(expected: &OutputFrame, got: &OutputFrame) -> Option<Divergence> {
    if encode_output(expected) == encode_output(got) {
        return None;
    }
    let (e, g) = (flatten(expected), flatten(got));
    for ((field, a), (_, b)) in e.iter().zip(&g) {
        if a != b {
            return Some(Divergence {
                field: field.clone(),
                expected: a.to_string(),
                got: b.to_string(),
            });
        }
    }
    // Same prefix, different lengths (a length field always differs first,
    // so this is only reached on an internal inconsistency).
    Some(Divergence {
        field: "output".into(),
        expected: format!("{} fields", e.len()),
        got: format!("{} fields", g.len()),
    })
}
