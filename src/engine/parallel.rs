//! Where a parallel region runs: split over the rayon pool when its work
//! pays for waking workers, inline on the calling thread otherwise (no
//! handoff at all). Either way every chunk is computed by the same code
//! with its own fixed order of sums, so the choice never changes a bit.

use rayon::prelude::*;

/// Multiply-adds below which a region runs inline: handing work to a parked
/// worker and joining it costs on the order of 10 us, which is about this
/// much scalar arithmetic.
pub const INLINE_WORK: usize = 1 << 16;

/// Runs `f(index, chunk)` over the consecutive `chunk_len`-value chunks of
/// `data`; in parallel only when the pool has more than one thread, there
/// is more than one chunk and `work_per_chunk` (multiply-adds, roughly)
/// times the chunk count reaches [`INLINE_WORK`].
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
    if rayon::current_num_threads() > 1
        && chunks > 1
        && work_per_chunk.saturating_mul(chunks) >= INLINE_WORK
    {
        data.par_chunks_mut(chunk_len)
            .enumerate()
            .for_each(|(i, chunk)| f(i, chunk));
    } else {
        data.chunks_mut(chunk_len)
            .enumerate()
            .for_each(|(i, chunk)| f(i, chunk));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Inline and split runs visit every chunk once with its own index.
    #[test]
    fn every_chunk_is_visited_once_inline_or_split() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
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
}
