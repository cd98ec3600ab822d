//! Where a parallel region runs: split over the rayon pool when its work
//! pays for waking workers, inline on the calling thread otherwise (no
//! handoff at all). Either way every chunk is computed by the same code
//! with its own fixed order of sums, so the choice never changes a bit.

use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use faer::MatMut;
use rayon::prelude::*;

/// Multiply-adds below which a region runs inline: handing work to a parked
/// worker and joining it costs on the order of 10 us, which is about this
/// much scalar arithmetic.
pub const INLINE_WORK: usize = 1 << 16;

/// How long a kept-awake worker looks for work before it gives up: longer
/// than the serial stretches between a forward pass's regions, short enough
/// that a worker held by a nested wait (see [`with_workers_awake`]) is back
/// at once.
const AWAKE_IDLE: Duration = Duration::from_millis(1);

thread_local! {
    /// Whether this thread is inside [`with_workers_awake`] already.
    static KEEPING_AWAKE: Cell<bool> = const { Cell::new(false) };
}

/// Sets the flag of the thread that runs `work` while it runs, whatever
/// way `work` ends: the helpers stop on it, and `join` waits for them.
struct AwakeGuard<'a>(&'a AtomicBool);

impl Drop for AwakeGuard<'_> {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Release);
        KEEPING_AWAKE.with(|k| k.set(false));
    }
}

/// Runs `work` (a forward pass: many regions with short serial stretches
/// between them) while the pool's other workers look for its tasks instead
/// of sleeping. A parked worker is woken by a system call and, on a
/// virtual machine, by the host rescheduling its halted CPU: tens of
/// microseconds each time, and much more on a busy host. Kept awake, a
/// worker takes each region's tasks as soon as they exist. Which thread
/// computes a chunk never changes its bits, so this changes timing only.
///
/// A helper that finds no task for 1 ms (`AWAKE_IDLE`) returns: one that a
/// nested wait has picked up on top of a task `work` waits for must not
/// hold that task up for longer. One picked up by `work`'s own thread
/// returns at once.
pub fn with_workers_awake<R: Send>(work: impl FnOnce() -> R + Send) -> R {
    let threads = rayon::current_num_threads();
    let Some(caller) = rayon::current_thread_index() else {
        return work();
    };
    if threads < 2 || KEEPING_AWAKE.with(Cell::get) {
        return work();
    }
    let done = AtomicBool::new(false);
    // `join` rather than a scope: its tasks live on the stack, so a forward
    // pass that allocates nothing still allocates nothing.
    let (result, ()) = rayon::join(
        || {
            KEEPING_AWAKE.with(|k| k.set(true));
            let _guard = AwakeGuard(&done);
            work()
        },
        || helpers(threads - 1, &done, caller),
    );
    result
}

/// `count` helpers, each on the thread that takes its task from the one
/// before: every worker but the caller's looks for work.
fn helpers(count: usize, done: &AtomicBool, caller: usize) {
    if count == 0 {
        return;
    }
    rayon::join(
        || {
            if rayon::current_thread_index() != Some(caller) {
                look_for_work(done)
            }
        },
        || helpers(count - 1, done, caller),
    );
}

/// Runs the pool's pending tasks until `done` or until none has come for
/// [`AWAKE_IDLE`].
fn look_for_work(done: &AtomicBool) {
    let mut idle_since = Instant::now();
    while !done.load(Ordering::Acquire) {
        match rayon::yield_now() {
            Some(rayon::Yield::Executed) => idle_since = Instant::now(),
            _ if idle_since.elapsed() > AWAKE_IDLE => return,
            _ => std::hint::spin_loop(),
        }
    }
}

/// Whether a region of `chunks` chunks of `work_per_chunk` multiply-adds
/// each goes to the pool: only when it has more than one thread, there is
/// more than one chunk and the work reaches [`INLINE_WORK`].
fn splits(chunks: usize, work_per_chunk: usize) -> bool {
    rayon::current_num_threads() > 1
        && chunks > 1
        && work_per_chunk.saturating_mul(chunks) >= INLINE_WORK
}

/// Runs `f(index, chunk)` over the consecutive `chunk_len`-value chunks of
/// `data`, in parallel when `splits` says so (`work_per_chunk` in
/// multiply-adds, roughly).
pub fn for_each_chunk<T: Send>(
    data: &mut [T],
    chunk_len: usize,
    work_per_chunk: usize,
    f: impl Fn(usize, &mut [T]) + Sync + Send,
) {
    if chunk_len == 0 {
        return;
    }
    let chunks = data.len().div_ceil(chunk_len);
    if splits(chunks, work_per_chunk) {
        data.par_chunks_mut(chunk_len)
            .enumerate()
            .for_each(|(i, chunk)| f(i, chunk));
    } else {
        data.chunks_mut(chunk_len)
            .enumerate()
            .for_each(|(i, chunk)| f(i, chunk));
    }
}

/// Runs `f(index, a_chunk, b_chunk)` over the consecutive `a_len`-value
/// chunks of `a`, each paired with the chunk of `b_len` values at the same
/// index of `b`, in parallel when `splits` says so: one task fills two
/// buffers (a scratch of its own and its output), with no region between.
pub fn for_each_chunk_pair<A: Send, B: Send>(
    (a, a_len): (&mut [A], usize),
    (b, b_len): (&mut [B], usize),
    work_per_chunk: usize,
    f: impl Fn(usize, &mut [A], &mut [B]) + Sync + Send,
) {
    if a_len == 0 || b_len == 0 {
        return;
    }
    let chunks = a.len().div_ceil(a_len);
    debug_assert_eq!(chunks, b.len().div_ceil(b_len));
    if splits(chunks, work_per_chunk) {
        a.par_chunks_mut(a_len)
            .zip(b.par_chunks_mut(b_len))
            .enumerate()
            .for_each(|(i, (a, b))| f(i, a, b));
    } else {
        a.chunks_mut(a_len)
            .zip(b.chunks_mut(b_len))
            .enumerate()
            .for_each(|(i, (a, b))| f(i, a, b));
    }
}

/// Runs `f(index, chunk, rows)` over the consecutive `chunk_len`-value
/// chunks of `data`, each paired with the next `block_rows` rows of
/// `matrix` (the last chunk and block may be shorter), split over the pool
/// when `splits` says so. For work whose output is a
/// row block of a column-major matrix rather than a contiguous slice.
pub fn for_each_chunk_with_rows<T: Send>(
    data: &mut [T],
    chunk_len: usize,
    matrix: MatMut<'_, f32>,
    block_rows: usize,
    work_per_chunk: usize,
    f: impl Fn(usize, &mut [T], MatMut<'_, f32>) + Sync + Send,
) {
    if chunk_len == 0 || block_rows == 0 {
        return;
    }
    let chunks = data.len().div_ceil(chunk_len);
    debug_assert_eq!(chunks, matrix.nrows().div_ceil(block_rows));
    let blocks = Blocks {
        chunk_len,
        block_rows,
    };
    if splits(chunks, work_per_chunk) {
        blocks.split(0, chunks, data, matrix, &f);
    } else {
        let mut rest = matrix;
        for (i, chunk) in data.chunks_mut(chunk_len).enumerate() {
            let rows = block_rows.min(rest.nrows());
            let (block, tail) = rest.split_at_row_mut(rows);
            rest = tail;
            f(i, chunk, block);
        }
    }
}

/// The sizes of [`for_each_chunk_with_rows`]'s pairs.
#[derive(Clone, Copy)]
struct Blocks {
    chunk_len: usize,
    block_rows: usize,
}

impl Blocks {
    /// Halves the pairs `first..first + count` until one is left, running
    /// the halves with `rayon::join`.
    fn split<T: Send>(
        self,
        first: usize,
        count: usize,
        data: &mut [T],
        matrix: MatMut<'_, f32>,
        f: &(impl Fn(usize, &mut [T], MatMut<'_, f32>) + Sync),
    ) {
        if count == 1 {
            return f(first, data, matrix);
        }
        let half = count / 2;
        let (low, high) = data.split_at_mut((half * self.chunk_len).min(data.len()));
        let rows = (half * self.block_rows).min(matrix.nrows());
        let (top, bottom) = matrix.split_at_row_mut(rows);
        rayon::join(
            || self.split(first, half, low, top, f),
            || self.split(first + half, count - half, high, bottom, f),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pool on which regions above the inline limit really split.
    fn two_threads() -> rayon::ThreadPool {
        rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap()
    }

    /// Inline and split runs visit every chunk once with its own index.
    #[test]
    fn every_chunk_is_visited_once_inline_or_split() {
        let pool = two_threads();
        for work in [1, INLINE_WORK] {
            let mut data = vec![0usize; 10];
            pool.install(|| {
                for_each_chunk(&mut data, 3, work, |i, chunk| {
                    chunk.iter_mut().for_each(|v| *v += i + 1)
                })
            });
            assert_eq!(data, [1, 1, 1, 2, 2, 2, 3, 3, 3, 4], "work {work}");
        }
    }

    /// Paired chunks keep their index on both sides, inline or split.
    #[test]
    fn paired_chunks_share_their_index() {
        let pool = two_threads();
        for work in [1, INLINE_WORK] {
            let (mut a, mut b) = (vec![0usize; 5], vec![0usize; 9]);
            pool.install(|| {
                for_each_chunk_pair((&mut a, 2), (&mut b, 3), work, |i, a, b| {
                    a.iter_mut().for_each(|v| *v = i + 1);
                    b.iter_mut().for_each(|v| *v = 10 * (i + 1));
                })
            });
            assert_eq!(a, [1, 1, 2, 2, 3], "work {work}");
            assert_eq!(b, [10, 10, 10, 20, 20, 20, 30, 30, 30], "work {work}");
        }
    }

    /// Regions run while the workers are kept awake visit every chunk once;
    /// nested calls and calls from outside a pool run `work` too, and the
    /// helpers are gone when the call returns (`join` waits for them).
    #[test]
    fn kept_awake_regions_visit_every_chunk_once() {
        let pool = two_threads();
        let (sum, nested) = pool.install(|| {
            with_workers_awake(|| {
                let mut data = vec![0usize; 64];
                for _ in 0..3 {
                    for_each_chunk(&mut data, 4, INLINE_WORK, |i, chunk| {
                        chunk.iter_mut().for_each(|v| *v += i)
                    });
                }
                let nested = with_workers_awake(|| 7);
                (data.iter().sum::<usize>(), nested)
            })
        });
        // Chunk i holds 4 values of 3 i each: 12 * (0 + ... + 15).
        assert_eq!((sum, nested), (12 * 120, 7));
        assert_eq!(with_workers_awake(|| 5), 5);
    }

    /// Inline and split runs pair every chunk with its own row block.
    #[test]
    fn every_chunk_meets_its_row_block_inline_or_split() {
        let pool = two_threads();
        for work in [1, INLINE_WORK] {
            let mut data = vec![0usize; 6];
            let mut m = vec![0.0f32; 2 * 5];
            pool.install(|| {
                let matrix = MatMut::from_column_major_slice_mut(&mut m, 5, 2);
                for_each_chunk_with_rows(&mut data, 2, matrix, 2, work, |i, chunk, mut rows| {
                    chunk.iter_mut().for_each(|v| *v = i + 1);
                    for c in 0..rows.ncols() {
                        rows.as_mut().col_mut(c).fill((10 * c + i + 1) as f32);
                    }
                })
            });
            assert_eq!(data, [1, 1, 2, 2, 3, 3], "work {work}");
            assert_eq!(m, [1.0, 1.0, 2.0, 2.0, 3.0, 11.0, 11.0, 12.0, 12.0, 13.0]);
        }
    }
}
