//! Building evaluated sequences: ground truth and tracker results of one
//! class (and its neighbour class) sorted into frames, from parsed label
//! files or from a whole seqmap on disk.

use std::path::Path;

use rayon::prelude::*;

use super::{EvalError, EvalFrame, EvalSequence, GtBox, TrackerBox};
use crate::kitti::{self, KittiError, Label, SeqmapEntry};
use crate::sensor::ObjectClass;

fn neighbour_name(class: ObjectClass) -> Option<&'static str> {
    match class {
        ObjectClass::Car => Some("van"),
        ObjectClass::Pedestrian => Some("person_sitting"),
        ObjectClass::Cyclist => None,
    }
}

/// Whether a KITTI type word is `class` (`Some(false)`), its neighbour class
/// (`Some(true)`) or neither (`None`).
fn class_role(kind: &str, class: ObjectClass) -> Option<bool> {
    if kind.eq_ignore_ascii_case(class.kitti_name()) {
        Some(false)
    } else if neighbour_name(class).is_some_and(|n| kind.eq_ignore_ascii_case(n)) {
        Some(true)
    } else {
        None
    }
}

/// Builds an evaluated sequence from parsed ground-truth labels and tracker
/// results (paths name the files in errors). `frame_count` frames are kept
/// (the devkit's count, see [`SeqmapEntry::devkit_frames`]); a record outside
/// them is an error. Records of other classes are dropped, as are
/// non-DontCare records with track id -1 (the devkit's "invalid" marker).
pub fn build_sequence(
    name: &str,
    frame_count: u32,
    class: ObjectClass,
    labels: Vec<Label>,
    labels_path: &Path,
    results: Vec<Label>,
    results_path: &Path,
) -> Result<EvalSequence, EvalError> {
    let mut frames: Vec<EvalFrame> = (0..frame_count).map(|_| EvalFrame::default()).collect();
    let out_of_range = |path: &Path, l: &Label| {
        EvalError::Kitti(KittiError::FrameOutOfRange {
            path: path.to_path_buf(),
            line: l.line,
            frame: l.frame,
            frame_count,
        })
    };
    for l in labels {
        let dontcare = l.is_dontcare();
        let role = class_role(&l.kind, class);
        if !dontcare && (role.is_none() || l.track_id == -1) {
            continue;
        }
        let Some(frame) = frames.get_mut(l.frame as usize) else {
            return Err(out_of_range(labels_path, &l));
        };
        if dontcare {
            frame.dontcare.push(l.bbox2d);
        } else {
            frame.gt.push(GtBox {
                track_id: l.track_id,
                neighbour: role == Some(true),
                truncation: l.truncated,
                occlusion: l.occluded,
                bbox2d: l.bbox2d,
                box3d: l.box3d,
            });
        }
    }
    for l in results {
        let Some(neighbour) = class_role(&l.kind, class) else {
            continue;
        };
        if l.track_id == -1 {
            continue;
        }
        let Some(frame) = frames.get_mut(l.frame as usize) else {
            return Err(out_of_range(results_path, &l));
        };
        if frame.tracker.iter().any(|t| t.track_id == l.track_id) {
            return Err(EvalError::DuplicateTrackId {
                path: results_path.to_path_buf(),
                line: l.line,
                frame: l.frame,
                track_id: l.track_id,
            });
        }
        frame.tracker.push(TrackerBox {
            track_id: l.track_id,
            neighbour,
            bbox2d: l.bbox2d,
            box3d: l.box3d,
            score: l.score.unwrap_or(-1.0),
        });
    }
    Ok(EvalSequence {
        name: name.to_string(),
        frames,
    })
}

/// Loads every sequence of a seqmap: ground truth from
/// `labels_dir/<seq>.txt`, results from `results_dir/<seq>.txt`. The
/// sequences load in parallel, but a failure is reported for the first bad
/// sequence in seqmap order, so the same inputs always give the same error.
pub fn load_split(
    labels_dir: &Path,
    results_dir: &Path,
    seqmap: &[SeqmapEntry],
    class: ObjectClass,
) -> Result<Vec<EvalSequence>, EvalError> {
    seqmap
        .par_iter()
        .map(|entry| {
            let lp = labels_dir.join(format!("{}.txt", entry.name));
            let rp = results_dir.join(format!("{}.txt", entry.name));
            let labels = kitti::read_labels(&lp)?;
            let results = kitti::read_results(&rp)?;
            build_sequence(
                &entry.name,
                entry.devkit_frames(),
                class,
                labels,
                &lp,
                results,
                &rp,
            )
        })
        .collect::<Vec<_>>()
        .into_iter()
        .collect()
}
