//! Tracklet storage: every live tracklet's id, box history (the last H 3D
//! and 2D boxes, oldest first), cached appearance features, hits and
//! misses, kept as flat arrays in the layout [`crate::engine::model::NetworkInputs`] reads,
//! so a frame's network inputs are borrowed, never copied. Rows stay in
//! birth order (the order of ids); removal compacts in place.

use super::lifecycle::{Age, Lifecycle};
use crate::engine::model::{BOX2D, BOX3D};

/// Structure-of-arrays store of the live tracklets.
#[derive(Debug, Default)]
pub(crate) struct Tracklets {
    /// H.
    history: usize,
    /// Widths of the cached appearance3d / appearance2d features (0 when
    /// the branch is absent).
    width3d: usize,
    width2d: usize,
    pub(crate) ids: Vec<u64>,
    pub(crate) len: Vec<usize>,
    /// `[M, H, 8]`, rows past `len` hold stale values.
    pub(crate) box3d: Vec<f32>,
    /// `[M, H, 4]`.
    pub(crate) box2d: Vec<f32>,
    /// `[M, width3d]`.
    pub(crate) appearance3d: Vec<f32>,
    /// `[M, width2d]`.
    pub(crate) appearance2d: Vec<f32>,
    pub(crate) ages: Vec<Age>,
}

/// What one detection gives the tracklet it starts or extends.
pub(crate) struct Observation<'a> {
    pub box3d: &'a [f32],
    pub box2d: &'a [f32],
    pub appearance3d: &'a [f32],
    pub appearance2d: &'a [f32],
}

impl Tracklets {
    pub(crate) fn new(history: usize, width3d: usize, width2d: usize) -> Self {
        Tracklets {
            history,
            width3d,
            width2d,
            ..Default::default()
        }
    }

    pub(crate) fn count(&self) -> usize {
        self.ids.len()
    }

    pub(crate) fn history(&self) -> usize {
        self.history
    }

    pub(crate) fn clear(&mut self) {
        self.ids.clear();
        self.len.clear();
        self.box3d.clear();
        self.box2d.clear();
        self.appearance3d.clear();
        self.appearance2d.clear();
        self.ages.clear();
    }

    /// Room for `more` tracklets beyond the live ones.
    pub(crate) fn reserve(&mut self, more: usize) {
        let (h, w3, w2) = (self.history, self.width3d, self.width2d);
        self.ids.reserve(more);
        self.len.reserve(more);
        self.ages.reserve(more);
        self.box3d.reserve(more * h * BOX3D);
        self.box2d.reserve(more * h * BOX2D);
        self.appearance3d.reserve(more * w3);
        self.appearance2d.reserve(more * w2);
    }

    /// Appends a tracklet with one box, `hits = 1`, `misses = 0`.
    pub(crate) fn push(&mut self, id: u64, obs: &Observation) {
        let h = self.history;
        self.ids.push(id);
        self.len.push(0);
        self.ages.push(Age::default());
        self.box3d.resize(self.box3d.len() + h * BOX3D, 0.0);
        self.box2d.resize(self.box2d.len() + h * BOX2D, 0.0);
        self.appearance3d
            .resize(self.appearance3d.len() + self.width3d, 0.0);
        self.appearance2d
            .resize(self.appearance2d.len() + self.width2d, 0.0);
        self.observe(self.ids.len() - 1, obs);
    }

    /// Tracklet `i` takes a detection: its boxes join the history (the
    /// oldest row leaves when H are held), its appearance replaces the
    /// cached one, `hits += 1`, `misses = 0`.
    pub(crate) fn observe(&mut self, i: usize, obs: &Observation) {
        let h = self.history;
        let row = if self.len[i] < h {
            self.len[i] += 1;
            self.len[i] - 1
        } else {
            let b3 = &mut self.box3d[i * h * BOX3D..(i + 1) * h * BOX3D];
            b3.copy_within(BOX3D.., 0);
            let b2 = &mut self.box2d[i * h * BOX2D..(i + 1) * h * BOX2D];
            b2.copy_within(BOX2D.., 0);
            h - 1
        };
        self.box3d[(i * h + row) * BOX3D..][..BOX3D].copy_from_slice(obs.box3d);
        self.box2d[(i * h + row) * BOX2D..][..BOX2D].copy_from_slice(obs.box2d);
        let (w3, w2) = (self.width3d, self.width2d);
        self.appearance3d[i * w3..(i + 1) * w3].copy_from_slice(obs.appearance3d);
        self.appearance2d[i * w2..(i + 1) * w2].copy_from_slice(obs.appearance2d);
        self.ages[i].matched();
    }

    /// Tracklet `i` found no detection.
    pub(crate) fn miss(&mut self, i: usize) {
        self.ages[i].missed();
    }

    /// Deletes every tracklet the lifecycle declares dead, keeping the
    /// order of the others.
    pub(crate) fn remove_dead(&mut self, life: &Lifecycle) {
        let (h, w3, w2) = (self.history, self.width3d, self.width2d);
        let mut kept = 0;
        for i in 0..self.count() {
            if life.is_dead(self.ages[i]) {
                continue;
            }
            if kept != i {
                self.ids[kept] = self.ids[i];
                self.len[kept] = self.len[i];
                self.ages[kept] = self.ages[i];
                move_row(&mut self.box3d, h * BOX3D, i, kept);
                move_row(&mut self.box2d, h * BOX2D, i, kept);
                move_row(&mut self.appearance3d, w3, i, kept);
                move_row(&mut self.appearance2d, w2, i, kept);
            }
            kept += 1;
        }
        self.ids.truncate(kept);
        self.len.truncate(kept);
        self.ages.truncate(kept);
        self.box3d.truncate(kept * h * BOX3D);
        self.box2d.truncate(kept * h * BOX2D);
        self.appearance3d.truncate(kept * w3);
        self.appearance2d.truncate(kept * w2);
    }
}

/// Copies row `from` of a `[_, width]` array over row `to < from`.
fn move_row(data: &mut [f32], width: usize, from: usize, to: usize) {
    data.copy_within(from * width..(from + 1) * width, to * width);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(v: f32) -> ([f32; 8], [f32; 4], [f32; 2], [f32; 0]) {
        ([v; 8], [v; 4], [v; 2], [])
    }

    fn push(t: &mut Tracklets, id: u64, v: f32) {
        let (b3, b2, a3, a2) = obs(v);
        t.push(
            id,
            &Observation {
                box3d: &b3,
                box2d: &b2,
                appearance3d: &a3,
                appearance2d: &a2,
            },
        );
    }

    #[test]
    fn history_keeps_the_last_h_oldest_first() {
        let mut t = Tracklets::new(3, 2, 0);
        push(&mut t, 1, 0.0);
        for v in 1..5 {
            let (b3, b2, a3, a2) = obs(v as f32);
            let o = Observation {
                box3d: &b3,
                box2d: &b2,
                appearance3d: &a3,
                appearance2d: &a2,
            };
            t.observe(0, &o);
        }
        assert_eq!(t.len[0], 3);
        let firsts: Vec<f32> = t.box3d.chunks(8).map(|r| r[0]).collect();
        assert_eq!(firsts, [2.0, 3.0, 4.0]);
        assert_eq!(t.box2d[8], 4.0);
        assert_eq!(t.appearance3d, [4.0, 4.0]);
        assert_eq!(t.ages[0], Age { hits: 5, misses: 0 });
    }

    #[test]
    fn removal_keeps_order_and_rows() {
        let mut t = Tracklets::new(2, 2, 0);
        for id in 1..=4 {
            push(&mut t, id, id as f32);
        }
        t.miss(0);
        t.miss(2);
        t.miss(2);
        t.remove_dead(&Lifecycle::new(1, 2));
        assert_eq!(t.ids, [1, 2, 4]);
        assert_eq!(t.appearance3d, [1.0, 1.0, 2.0, 2.0, 4.0, 4.0]);
        assert_eq!(t.box3d[2 * 2 * 8], 4.0);
        let misses: Vec<u32> = t.ages.iter().map(|a| a.misses).collect();
        assert_eq!(misses, [1, 0, 0]);
        t.remove_dead(&Lifecycle::new(1, 1));
        assert_eq!(t.ids, [2, 4]);
    }
}
