//! The AB3DMOT track lifecycle (MODEL.md section 6) that the learned
//! tracker and the Kalman baseline share: fresh ids from 1 in birth order,
//! hits and misses, which tracks a frame reports, and when a track dies.
//! The two trackers differ in how they associate, never in these rules.

/// How long a track has been seen and missed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Age {
    /// Frames with a detection, its birth included.
    pub hits: u32,
    /// Consecutive frames without one.
    pub misses: u32,
}

impl Age {
    /// A track born in the current frame.
    pub const BORN: Age = Age { hits: 1, misses: 0 };

    /// The track took a detection this frame.
    pub fn matched(&mut self) {
        self.hits = self.hits.saturating_add(1);
        self.misses = 0;
    }

    /// The track found no detection this frame.
    pub fn missed(&mut self) {
        self.misses = self.misses.saturating_add(1);
    }
}

/// Ids, the frame counter and the reporting and deletion rules of one
/// sequence.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Lifecycle {
    min_hits: u32,
    max_age: u32,
    next_id: u64,
    frame: u64,
}

impl Lifecycle {
    /// A new sequence: ids from 1, frame 0.
    pub fn new(min_hits: u32, max_age: u32) -> Self {
        Lifecycle {
            min_hits,
            max_age,
            next_id: 1,
            frame: 0,
        }
    }

    /// Changes the rules between frames; ids and the frame count go on.
    pub fn set_rules(&mut self, min_hits: u32, max_age: u32) {
        self.min_hits = min_hits;
        self.max_age = max_age;
    }

    /// Starts a new sequence with the same rules.
    pub fn reset(&mut self) {
        *self = Lifecycle::new(self.min_hits, self.max_age);
    }

    /// Frames completed so far (the index of the current frame).
    pub fn frame(&self) -> u64 {
        self.frame
    }

    /// The id of a track born now: never reused within the sequence.
    pub fn birth(&mut self) -> u64 {
        let id = self.next_id;
        self.next_id += 1;
        id
    }

    /// Whether a track matched or born in the current frame is reported:
    /// it has `min_hits` hits, or the sequence is still in its first
    /// `min_hits` frames.
    pub fn reported(&self, age: Age) -> bool {
        age.misses == 0 && (age.hits >= self.min_hits || self.frame < u64::from(self.min_hits))
    }

    /// Whether a track is deleted after the current frame.
    pub fn is_dead(&self, age: Age) -> bool {
        age.misses >= self.max_age
    }

    /// Closes the current frame.
    pub fn end_frame(&mut self) {
        self.frame += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ab3dmot_rules_by_hand() {
        // min_hits 3, max_age 2: a track born in frame 0 is reported during
        // the warm-up (frames 0-2) whatever its hits; one born in frame 3
        // only from its third hit (frame 5) on.
        let mut life = Lifecycle::new(3, 2);
        let early = life.birth();
        assert!(life.reported(Age::BORN));
        life.end_frame();
        life.end_frame();
        life.end_frame();
        let late = life.birth();
        assert_eq!((early, late), (1, 2));
        let mut age = Age::BORN;
        assert!(!life.reported(age));
        life.end_frame();
        age.matched();
        assert!(!life.reported(age));
        life.end_frame();
        age.matched();
        assert!(life.reported(age));
        age.missed();
        assert!(!life.reported(age), "a missed track is not reported");
        assert!(!life.is_dead(age));
        age.missed();
        assert!(life.is_dead(age));
        life.reset();
        assert_eq!((life.birth(), life.frame()), (1, 0));
    }
}
