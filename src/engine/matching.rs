//! Linear sum assignment with the semantics of
//! `scipy.optimize.linear_sum_assignment(C, maximize)`, including which of
//! several optimal assignments is returned when there are ties.
//!
//! The solver is the shortest augmenting path method of Crouse, "On
//! implementing 2D rectangular assignment algorithms" (IEEE TAES 2016),
//! which SciPy (>= 1.4) uses, with the choices that fix SciPy's answer on
//! ties:
//! - a matrix with more rows than columns is solved transposed;
//! - `maximize` solves the negated matrix;
//! - rows are augmented in index order; each search scans the not yet
//!   reached columns starting from the *highest* index (so a constant matrix
//!   gives the identity), keeps a column's path only on a strict
//!   improvement, and among equally short columns prefers the first one
//!   scanned that is still unassigned (otherwise the first one scanned);
//!   the chosen column is removed from the scan list by moving the last
//!   entry into its place.
//!
//! Pairs come back sorted by row, as SciPy's `(row_ind, col_ind)`.
//! [`linear_sum_assignment_into`] is the same solver over a reusable
//! [`AssignmentWorkspace`], for callers that must not allocate per call.
//! Non-finite entries are an error (never a hang); an empty matrix gives no
//! pairs.

use thiserror::Error;

/// Why an assignment could not be computed.
#[derive(Debug, Error, PartialEq)]
pub enum MatchError {
    #[error("cost matrix has {len} entries, expected {nrows} x {ncols}")]
    Shape {
        len: usize,
        nrows: usize,
        ncols: usize,
    },
    #[error("cost matrix entry ({row}, {col}) is not finite: {value}")]
    NonFinite { row: usize, col: usize, value: f64 },
    #[error("cost matrix is infeasible (reduced costs overflowed)")]
    Infeasible,
}

/// Solve the rectangular assignment problem on a row-major `nrows x ncols`
/// matrix: `min(nrows, ncols)` pairs `(row, col)`, sorted by row, with the
/// least (or, with `maximize`, greatest) total cost; ties resolved exactly
/// as SciPy resolves them.
pub fn linear_sum_assignment(
    cost: &[f64],
    nrows: usize,
    ncols: usize,
    maximize: bool,
) -> Result<Vec<(usize, usize)>, MatchError> {
    let mut pairs = Vec::new();
    linear_sum_assignment_into(
        cost,
        nrows,
        ncols,
        maximize,
        &mut AssignmentWorkspace::default(),
        &mut pairs,
    )?;
    Ok(pairs)
}

/// [`linear_sum_assignment`] on an f32 matrix (widened exactly to f64, as
/// SciPy widens float32 input).
pub fn linear_sum_assignment_f32(
    cost: &[f32],
    nrows: usize,
    ncols: usize,
    maximize: bool,
) -> Result<Vec<(usize, usize)>, MatchError> {
    let wide: Vec<f64> = cost.iter().map(|&v| f64::from(v)).collect();
    linear_sum_assignment(&wide, nrows, ncols, maximize)
}

/// Reusable buffers of the solver: with them, [`linear_sum_assignment_into`]
/// allocates only when a matrix is larger than every one solved before.
#[derive(Debug, Default)]
pub struct AssignmentWorkspace {
    work: Vec<f64>,
    u: Vec<f64>,
    v: Vec<f64>,
    col4row: Vec<Option<usize>>,
    row4col: Vec<Option<usize>>,
    path: Vec<usize>,
    dist: Vec<f64>,
    row_seen: Vec<bool>,
    col_seen: Vec<bool>,
    remaining: Vec<usize>,
}

/// [`linear_sum_assignment`] into `pairs` (cleared first), with the
/// solver's buffers in `ws`: the same answer, no allocation once `ws` and
/// `pairs` have seen a matrix of this size.
pub fn linear_sum_assignment_into(
    cost: &[f64],
    nrows: usize,
    ncols: usize,
    maximize: bool,
    ws: &mut AssignmentWorkspace,
    pairs: &mut Vec<(usize, usize)>,
) -> Result<(), MatchError> {
    pairs.clear();
    if nrows.checked_mul(ncols) != Some(cost.len()) {
        return Err(MatchError::Shape {
            len: cost.len(),
            nrows,
            ncols,
        });
    }
    if let Some(k) = cost.iter().position(|v| !v.is_finite()) {
        return Err(MatchError::NonFinite {
            row: k / ncols,
            col: k % ncols,
            value: cost[k],
        });
    }
    if nrows == 0 || ncols == 0 {
        return Ok(());
    }
    let transpose = nrows > ncols;
    let (nr, nc) = if transpose {
        (ncols, nrows)
    } else {
        (nrows, ncols)
    };
    let sign = if maximize { -1.0 } else { 1.0 };
    ws.work.clear();
    ws.work.extend((0..nr * nc).map(|k| {
        let (i, j) = (k / nc, k % nc);
        let v = if transpose {
            cost[j * ncols + i]
        } else {
            cost[i * ncols + j]
        };
        sign * v
    }));
    Solver::new(ws, nr, nc).solve()?;
    pairs.extend(
        ws.col4row
            .iter()
            .enumerate()
            .filter_map(|(i, &j)| j.map(|j| if transpose { (j, i) } else { (i, j) })),
    );
    pairs.sort_unstable();
    Ok(())
}

/// The shortest augmenting path solver on a matrix with `nr <= nc`,
/// minimising, over the buffers of an [`AssignmentWorkspace`]: `work` the
/// cost matrix, `u`/`v` the dual variables of rows and columns, and per
/// search the predecessor row of each column (`path`), shortest path
/// lengths, which rows / columns were reached and the columns not reached
/// yet.
struct Solver<'a> {
    ws: &'a mut AssignmentWorkspace,
    nr: usize,
    nc: usize,
}

impl<'a> Solver<'a> {
    fn new(ws: &'a mut AssignmentWorkspace, nr: usize, nc: usize) -> Self {
        // Row buffers get room for `nc` too: a matrix solved transposed
        // (more rows than columns) then needs no new allocation.
        fn reset<T: Clone>(buf: &mut Vec<T>, len: usize, room: usize, value: T) {
            buf.clear();
            buf.reserve(room);
            buf.resize(len, value);
        }
        reset(&mut ws.u, nr, nc, 0.0);
        reset(&mut ws.v, nc, nc, 0.0);
        reset(&mut ws.col4row, nr, nc, None);
        reset(&mut ws.row4col, nc, nc, None);
        reset(&mut ws.path, nc, nc, 0);
        reset(&mut ws.dist, nc, nc, f64::INFINITY);
        reset(&mut ws.row_seen, nr, nc, false);
        reset(&mut ws.col_seen, nc, nc, false);
        Solver { ws, nr, nc }
    }

    fn solve(mut self) -> Result<(), MatchError> {
        for row in 0..self.nr {
            let (sink, min_val) = self.shortest_path(row)?;
            self.update_duals(row, min_val);
            self.augment(row, sink);
        }
        // Every row was assigned by its augmentation.
        if self.ws.col4row.iter().any(Option::is_none) {
            return Err(MatchError::Infeasible);
        }
        Ok(())
    }

    /// Dijkstra-like search from `start` for the nearest free column in the
    /// reduced costs; returns that column and the path length. Each round
    /// removes one column from the scan list, so it ends within `nc` rounds.
    fn shortest_path(&mut self, start: usize) -> Result<(usize, f64), MatchError> {
        let nc = self.nc;
        let ws = &mut *self.ws;
        ws.row_seen.fill(false);
        ws.col_seen.fill(false);
        ws.dist.fill(f64::INFINITY);
        // Columns not reached yet, highest index first.
        ws.remaining.clear();
        ws.remaining.extend((0..nc).rev());
        let mut min_val = 0.0;
        let mut i = start;
        loop {
            ws.row_seen[i] = true;
            let mut best: Option<(usize, f64)> = None;
            for (pos, &j) in ws.remaining.iter().enumerate() {
                let reduced = min_val + ws.work[i * nc + j] - ws.u[i] - ws.v[j];
                if reduced < ws.dist[j] {
                    ws.path[j] = i;
                    ws.dist[j] = reduced;
                }
                let d = ws.dist[j];
                let better = match best {
                    None => d < f64::INFINITY,
                    Some((_, low)) => d < low || (d == low && ws.row4col[j].is_none()),
                };
                if better {
                    best = Some((pos, d));
                }
            }
            let (pos, low) = best.ok_or(MatchError::Infeasible)?;
            min_val = low;
            let j = ws.remaining.swap_remove(pos);
            ws.col_seen[j] = true;
            match ws.row4col[j] {
                None => return Ok((j, min_val)),
                Some(next) => i = next,
            }
        }
    }

    fn update_duals(&mut self, start: usize, min_val: f64) {
        let ws = &mut *self.ws;
        ws.u[start] += min_val;
        for i in (0..self.nr).filter(|&i| i != start && ws.row_seen[i]) {
            if let Some(j) = ws.col4row[i] {
                ws.u[i] += min_val - ws.dist[j];
            }
        }
        for j in (0..self.nc).filter(|&j| ws.col_seen[j]) {
            ws.v[j] -= min_val - ws.dist[j];
        }
    }

    /// Flip the alternating path ending at `sink` back to `start`.
    fn augment(&mut self, start: usize, sink: usize) {
        let ws = &mut *self.ws;
        let mut j = sink;
        loop {
            let i = ws.path[j];
            ws.row4col[j] = Some(i);
            let previous = ws.col4row[i].replace(j);
            if i == start {
                break;
            }
            // A row on the path other than `start` was assigned before.
            match previous {
                Some(p) => j = p,
                None => break,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_matrices() {
        assert_eq!(linear_sum_assignment(&[], 0, 5, false), Ok(vec![]));
        assert_eq!(linear_sum_assignment(&[], 5, 0, true), Ok(vec![]));
        assert_eq!(linear_sum_assignment(&[], 0, 0, false), Ok(vec![]));
        assert_eq!(linear_sum_assignment_f32(&[], 3, 0, true), Ok(vec![]));
    }

    #[test]
    fn non_finite_is_an_error() {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let c = [1.0, 2.0, 3.0, bad, 5.0, 6.0];
            let err = linear_sum_assignment(&c, 2, 3, false).unwrap_err();
            assert!(matches!(err, MatchError::NonFinite { row: 1, col: 0, .. }));
            assert!(linear_sum_assignment(&c, 3, 2, true).is_err());
        }
        let c = [0.5f32, f32::NAN];
        assert!(linear_sum_assignment_f32(&c, 1, 2, true).is_err());
    }

    #[test]
    fn shape_mismatch_is_an_error() {
        let err = linear_sum_assignment(&[1.0, 2.0, 3.0], 2, 2, false).unwrap_err();
        assert_eq!(
            err,
            MatchError::Shape {
                len: 3,
                nrows: 2,
                ncols: 2
            }
        );
        assert!(linear_sum_assignment(&[], usize::MAX, 2, false).is_err());
    }

    #[test]
    fn huge_finite_entries_do_not_panic() {
        // Reduced costs overflow to infinity; either an answer or a typed
        // error is fine, a panic or a hang is not.
        let c = [f64::MAX, -f64::MAX, -f64::MAX, f64::MAX];
        let _ = linear_sum_assignment(&c, 2, 2, false);
        let _ = linear_sum_assignment(&c, 2, 2, true);
    }

    #[test]
    fn small_case_by_hand() {
        // The SciPy documentation example: rows 0, 1, 2 -> cols 1, 0, 2,
        // total cost 5.
        let c = [4.0, 1.0, 3.0, 2.0, 0.0, 5.0, 3.0, 2.0, 2.0];
        assert_eq!(
            linear_sum_assignment(&c, 3, 3, false),
            Ok(vec![(0, 1), (1, 0), (2, 2)])
        );
    }

    #[test]
    fn reused_workspace_gives_the_fresh_answer() {
        // One workspace over matrices of changing shapes (and the larger one
        // first, so later calls run on buffers longer than needed).
        let mut ws = AssignmentWorkspace::default();
        let mut pairs = vec![(9, 9)];
        let doc = [4.0, 1.0, 3.0, 2.0, 0.0, 5.0, 3.0, 2.0, 2.0];
        let wide = [0.9, 0.1, 0.8, 0.2, 0.3, 0.7, 0.6, 0.4];
        for (cost, r, c, max) in [
            (&doc[..], 3, 3, false),
            (&wide[..], 2, 4, true),
            (&wide[..], 4, 2, true),
            (&doc[..], 3, 3, true),
            (&[][..], 0, 3, true),
        ] {
            linear_sum_assignment_into(cost, r, c, max, &mut ws, &mut pairs).unwrap();
            assert_eq!(Ok(pairs.clone()), linear_sum_assignment(cost, r, c, max));
        }
        assert!(pairs.is_empty());
    }
}
