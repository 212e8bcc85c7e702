//! Deterministic data-parallel loops. Each output element is written by exactly one task from
//! read-only inputs, so results do not depend on the thread count. Small arrays run serially:
//! on the small grids of the tests the cost of a rayon dispatch (microseconds) exceeds the
//! work of a whole multigrid level. In a pool of one thread every loop runs on the calling
//! thread: handing work to the pool's one worker and waiting for it only adds the hand-over
//! (about 6 % of a rig step at `RAYON_NUM_THREADS=1`, in futex wake-ups and yields).

use rayon::prelude::*;

/// Below this many elements a loop runs on the calling thread.
pub(crate) const PAR_MIN_LEN: usize = 16_384;
/// Elements per rayon task, at least.
pub(crate) const TASK_LEN: usize = 4_096;

/// True when a loop over `len` elements should run on the calling thread.
#[inline]
pub(crate) fn serial(len: usize) -> bool {
    len < PAR_MIN_LEN || rayon::current_num_threads() == 1
}

/// Calls `f(row, slice)` for each consecutive row of `row_len` elements of `out`.
pub(crate) fn for_rows<T, F>(out: &mut [T], row_len: usize, f: F)
where
    T: Send,
    F: Fn(usize, &mut [T]) + Sync + Send,
{
    if serial(out.len()) {
        out.chunks_mut(row_len).enumerate().for_each(|(r, o)| f(r, o));
    } else {
        let rows_per_task = (TASK_LEN / row_len.max(1)).max(1);
        out.par_chunks_mut(row_len).enumerate().with_min_len(rows_per_task).for_each(|(r, o)| f(r, o));
    }
}

/// `for_rows` with a second output of one element per row: `f(row, slice, &mut per_row[row])`
/// (a row's partial sum, say, computed in the pass that writes the row).
pub(crate) fn for_rows_and<T, S, F>(out: &mut [T], row_len: usize, per_row: &mut [S], f: F)
where
    T: Send,
    S: Send,
    F: Fn(usize, &mut [T], &mut S) + Sync + Send,
{
    assert_eq!(out.len(), row_len * per_row.len(), "one element of per_row per row");
    if serial(out.len()) {
        out.chunks_mut(row_len).zip(per_row.iter_mut()).enumerate().for_each(|(r, (o, s))| f(r, o, s));
    } else {
        let rows_per_task = (TASK_LEN / row_len.max(1)).max(1);
        out.par_chunks_mut(row_len)
            .zip(per_row.par_iter_mut())
            .enumerate()
            .with_min_len(rows_per_task)
            .for_each(|(r, (o, s))| f(r, o, s));
    }
}

/// Calls `f(first_row, block, &mut scratch[b])` for the consecutive blocks of `rows_per_block`
/// rows (of `row_len` elements) of `out`, block b with its own scratch, so that a block can
/// carry values from one row to the next; serial (one block of every row, `scratch[0]`) below
/// `PAR_MIN_LEN` elements or in a one-thread pool. `scratch` holds at least one element per
/// block.
pub(crate) fn for_row_blocks<T, S, F>(out: &mut [T], row_len: usize, rows_per_block: usize, scratch: &mut [S], f: F)
where
    T: Send,
    S: Send,
    F: Fn(usize, &mut [T], &mut S) + Sync + Send,
{
    if serial(out.len()) {
        f(0, out, &mut scratch[0]);
    } else {
        let block_len = row_len * rows_per_block.max(1);
        assert!(scratch.len() >= out.len().div_ceil(block_len), "one scratch per block");
        out.par_chunks_mut(block_len)
            .zip(scratch.par_iter_mut())
            .enumerate()
            .for_each(|(b, (o, s))| f(b * rows_per_block.max(1), o, s));
    }
}

/// Calls `f(index, &mut element)` for every element of `out`, any element type (a field value,
/// or a struct of a cell's outputs); serial below `PAR_MIN_LEN` elements or in a one-thread pool.
pub(crate) fn for_each<T, F>(out: &mut [T], f: F)
where
    T: Send,
    F: Fn(usize, &mut T) + Sync + Send,
{
    if serial(out.len()) {
        out.iter_mut().enumerate().for_each(|(i, o)| f(i, o));
    } else {
        out.par_chunks_mut(TASK_LEN).enumerate().for_each(|(b, o)| {
            for (i, x) in o.iter_mut().enumerate() {
                f(b * TASK_LEN + i, x);
            }
        });
    }
}
