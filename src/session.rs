//! The one driver of the learned tracker. Every product surface steps it
//! through a [`Session`]: the CLI's `track`, `sweep`, `demo` and `replay`,
//! the C API and the Python package. A session holds the weights read once
//! (named by their SHA-256, validated from the same bytes), the effective
//! [`Config`], the thread pool every step runs inside (so a frame's parallel
//! regions never hand work across pools), and an optional record of every
//! input and output (`docs/record-format.md`).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use crate::config::{Config, ConfigOverrides};
use crate::engine::model::Model;
use crate::error::{Error, Result};
use crate::io::record::{OutputFrame, RecordWriter, RecordedFrame, RunSettings};
use crate::io::sha256;
use crate::limits;
use crate::sensor::{Image, ObjectClass};
use crate::tracker::{Detection, Frame, FrameOutput, Tracker};

/// A validated model with the SHA-256 of the bytes it came from.
pub struct Weights {
    pub model: Model,
    pub sha256: [u8; 32],
    /// Path or other name of the source, for records and messages.
    pub origin: String,
}

impl Weights {
    /// Reads and validates a weights file.
    pub fn read(path: &Path) -> Result<Weights> {
        let bytes = crate::engine::weights::read_bounded(path)?;
        Self::from_bytes(bytes, &path.display().to_string())
    }

    /// Validates weights held in memory; `origin` names them.
    pub fn from_bytes(bytes: Vec<u8>, origin: &str) -> Result<Weights> {
        let sha256 = sha256::digest(&bytes);
        Ok(Weights {
            model: Model::from_bytes(bytes, origin)?,
            sha256,
            origin: origin.to_string(),
        })
    }
}

/// A dedicated rayon pool whose threads are joined when it is dropped, so
/// a freed tracker leaves no thread (nor its thread-locals) behind. The
/// KITTI runner shares one between the sequences it tracks at once.
pub(crate) struct Pool {
    pool: Option<rayon::ThreadPool>,
    threads: Arc<Mutex<Vec<JoinHandle<()>>>>,
}

impl Pool {
    pub(crate) fn new(threads: usize) -> Result<Pool> {
        limits::check_threads(threads).map_err(|p| Error::input("threads", p))?;
        let handles: Arc<Mutex<Vec<JoinHandle<()>>>> = Arc::default();
        let spawned = Arc::clone(&handles);
        let built = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .spawn_handler(move |thread| {
                let handle = std::thread::Builder::new().spawn(|| thread.run())?;
                spawned
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .push(handle);
                Ok(())
            })
            .build();
        let (built, failure) = match built {
            Ok(built) => (Some(built), None),
            Err(e) => (None, Some(e)),
        };
        let pool = Pool {
            pool: built,
            threads: handles,
        };
        match failure {
            None => Ok(pool),
            // rayon tells the threads it did start to exit; dropping `pool`
            // joins them, so a failed creation leaves no thread behind.
            Some(e) => Err(Error::input("threads", e.to_string())),
        }
    }
}

impl Drop for Pool {
    fn drop(&mut self) {
        // Dropping the pool tells its threads to exit once idle.
        drop(self.pool.take());
        let handles = std::mem::take(&mut *self.threads.lock().unwrap_or_else(|p| p.into_inner()));
        for handle in handles {
            // A worker that panicked has nothing left to clean up.
            let _ = handle.join();
        }
    }
}

/// Runs `work` on a worker of `pool`, or of rayon's global pool: a step's
/// parallel regions then start from inside the pool instead of each waking
/// a worker and parking the caller.
pub(crate) fn run_inside<R: Send>(pool: Option<&Pool>, work: impl FnOnce() -> R + Send) -> R {
    match pool.and_then(|p| p.pool.as_ref()) {
        Some(pool) => pool.install(work),
        None => rayon::scope(|_| work()),
    }
}

/// A record being written: the file and its writer.
struct Recording {
    path: PathBuf,
    writer: RecordWriter<std::io::BufWriter<std::fs::File>>,
}

/// One tracker over one sequence.
pub struct Session {
    settings: RunSettings,
    pool: Option<Pool>,
    tracker: Tracker,
    /// Reused conversion buffer.
    detections: Vec<Detection>,
    recording: Option<Recording>,
}

impl Session {
    /// A session on the weights at `path` with `overrides` applied to their
    /// defaults (see [`Session::new`] for `threads`).
    pub fn open(path: &Path, overrides: &ConfigOverrides, threads: usize) -> Result<Session> {
        let weights = Weights::read(path)?;
        let config = weights.model.config().with_overrides(overrides)?;
        Session::new(weights, config, threads)
    }

    /// A fresh tracker (ids from 1) with `config` (usually the weights'
    /// defaults with overrides). `threads == 0` runs every step on rayon's
    /// global pool, otherwise on a dedicated pool of that many threads
    /// (joined when the session is dropped).
    pub fn new(weights: Weights, config: Config, threads: usize) -> Result<Session> {
        let pool = match threads {
            0 => None,
            n => Some(Pool::new(n)?),
        };
        // Made inside the pool, so its workspace is sized for the pool's threads.
        let model = Arc::new(weights.model);
        let tracker_config = config.clone();
        let tracker = run_inside(pool.as_ref(), || {
            Tracker::with_config(model, tracker_config)
        })?;
        Ok(Session {
            settings: RunSettings {
                weights_sha256: weights.sha256,
                weights_path: weights.origin,
                config,
            },
            pool,
            tracker,
            detections: Vec::new(),
            recording: None,
        })
    }

    pub fn settings(&self) -> &RunSettings {
        &self.settings
    }

    pub fn model(&self) -> &Model {
        self.tracker.model()
    }

    /// M: the tracklets the next frame associates against.
    pub fn tracklets(&self) -> usize {
        self.tracker.tracklets().len()
    }

    /// The class the weights track (every detection is of it).
    pub fn class(&self) -> ObjectClass {
        self.tracker.class()
    }

    /// The latest step's outputs; `None` before the first step.
    pub fn output(&self) -> Option<&FrameOutput> {
        (self.tracker.frames() > 0).then(|| self.tracker.output())
    }

    /// Records every following step (inputs and outputs) to a new file at
    /// `path`, for `autoselect replay`.
    pub fn record_to(&mut self, path: &Path) -> Result<()> {
        let io = |source| Error::Io {
            path: path.to_path_buf(),
            source,
        };
        let file = std::fs::File::create(path).map_err(io)?;
        let writer =
            RecordWriter::new(std::io::BufWriter::new(file), &self.settings).map_err(io)?;
        self.recording = Some(Recording {
            path: path.to_path_buf(),
            writer,
        });
        Ok(())
    }

    /// Ends the record started by [`Session::record_to`]: writes its end
    /// marker and returns the outputs' SHA-256 (`None` when not recording).
    pub fn finish_recording(&mut self) -> Result<Option<[u8; 32]>> {
        let Some(Recording { path, writer }) = self.recording.take() else {
            return Ok(None);
        };
        let (mut sink, digest) = writer.finish().map_err(|source| Error::Io {
            path: path.clone(),
            source,
        })?;
        sink.flush().map_err(|source| Error::Io { path, source })?;
        Ok(Some(digest))
    }

    /// Runs `work` with this session on a worker of its pool (or of
    /// rayon's global pool): the steps `work` makes then run where they are,
    /// without handing each frame to the pool and parking the caller.
    pub fn in_pool<R: Send>(&mut self, work: impl FnOnce(&mut Session) -> R + Send) -> R {
        Session::in_pool_of(self, |session| session, work)
    }

    /// [`Session::in_pool`] for a `holder` of a session (`session_of`
    /// finds it), which `work` receives whole.
    pub fn in_pool_of<T: Send + ?Sized, R: Send>(
        holder: &mut T,
        session_of: impl Fn(&mut T) -> &mut Session,
        work: impl FnOnce(&mut T) -> R + Send,
    ) -> R {
        // Taken out while `work` runs on it: the steps inside then find no
        // pool of their own to enter and run on the current worker.
        let pool = session_of(holder).pool.take();
        let result = run_inside(pool.as_ref(), || work(&mut *holder));
        session_of(holder).pool = pool;
        result
    }

    /// Runs one frame given as the tracker's own borrowed input, inside the
    /// session's pool. A rejected frame leaves the tracker untouched.
    pub fn step(&mut self, frame: &Frame) -> Result<&FrameOutput> {
        let tracker = &mut self.tracker;
        run_inside(self.pool.as_ref(), || tracker.step(frame).map(|_| ()))?;
        if let Some(recording) = &mut self.recording {
            let input = RecordedFrame::from_frame(frame);
            let output = OutputFrame::from(self.tracker.output());
            recording
                .writer
                .frame(&input, &output)
                .map_err(|source| Error::Io {
                    path: recording.path.clone(),
                    source,
                })?;
        }
        Ok(self.tracker.output())
    }

    /// Runs one frame given as a record's input.
    pub fn step_recorded(&mut self, input: &RecordedFrame) -> Result<&FrameOutput> {
        let class = self.tracker.class();
        let mut detections = std::mem::take(&mut self.detections);
        detections.clear();
        detections.extend(input.detections.iter().map(|d| Detection {
            box3d: d.box3d,
            score: d.score,
            class,
            bbox2d: d.bbox2d,
        }));
        let result = input
            .image
            .as_ref()
            .map(Image::from_rgb)
            .transpose()
            .and_then(|image| {
                let frame = Frame {
                    detections: &detections,
                    calibration: input.calib.as_ref(),
                    image,
                    scan: input.lidar.as_ref().map(|l| &l.points[..]),
                };
                self.step(&frame).map(|_| ())
            });
        self.detections = detections;
        result.map(|()| self.tracker.output())
    }
}
