//! The pressure Poisson equation: conjugate gradients preconditioned by one geometric multigrid
//! V-cycle (MGCG, Tatebe 1993).
//!
//! ## The operator
//! On cell `c` with faces `f` (aperture-weighted coefficients `C_f >= 0`, see `solver`),
//!
//! ```text
//!   (K x)_c = sum_f C_f (x_c - x_nb(f))  +  sum_{f on a Dirichlet side} 2 C_f x_c
//! ```
//!
//! the second sum for boundary faces with a prescribed pressure, which sits half a cell from
//! the centre (hence the 2; the boundary value of the increment is zero). `K` is symmetric
//! positive semi-definite; it is singular (constants in its null space) when no face is
//! Dirichlet, e.g. a closed cavity or a periodic box. Then the right-hand side is projected onto
//! the range (its mean over the unknown cells removed) and so are the iterates. Cells whose
//! faces are all closed are not unknowns: their row is the identity with zero right-hand side.
//!
//! ## Multigrid
//! Cell-centred coarsening by 2 along every axis with at least 3 cells (an odd count ends in a
//! coarse cell with one child; a periodic axis coarsens only when even and at least 4); the
//! coarse face coefficient is the sum of the fine face coefficients it covers times `h/H` along
//! its normal (1/2 where that axis was coarsened), which keeps the coarse operator a flux balance
//! of the same aperture field: a closed face stays closed on every level. Restriction sums the
//! eight (four, two) fine residuals, prolongation injects (its transpose), so the V-cycle with
//! symmetric red-black Gauss-Seidel (red-black before, black-red after) and a fixed number of
//! symmetric sweeps on the coarsest level is a symmetric positive definite preconditioner, as CG
//! requires. Convergence per V-cycle is that of cell-centred multigrid with piecewise-constant
//! transfer (~0.3); CG makes up for it and for the cut cells.
//!
//! ## Parallelism and determinism
//! Every kernel writes whole rows (fixed j, k) of its output from read-only inputs (a red-black
//! half-sweep writes one colour from the other, in place), and dot products sum per-row partials in row order,
//! so results do not depend on the number of rayon threads. All buffers are sized in `new`.

use super::FluidError;
use super::par::{for_each, for_rows, for_rows_and};

/// Convergence control of the pressure solve.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PoissonParams {
    /// Stop when ||r||_2 <= relative_tolerance * ||b||_2 ...
    pub relative_tolerance: f64,
    /// ... or when ||r||_2 <= absolute_tolerance (units of the right-hand side).
    pub absolute_tolerance: f64,
    /// Give up (with `FluidError::NoConvergence`) after this many CG iterations.
    pub max_iterations: usize,
    /// Red-black Gauss-Seidel sweeps before and after the coarse correction.
    pub smoothing_sweeps: usize,
}

impl Default for PoissonParams {
    fn default() -> Self {
        PoissonParams { relative_tolerance: 1e-8, absolute_tolerance: 0.0, max_iterations: 200, smoothing_sweeps: 2 }
    }
}

/// Outcome of a converged solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoissonReport {
    pub iterations: usize,
    /// ||r||_2 / ||b||_2 at exit (0 when b = 0).
    pub relative_residual: f64,
    /// ||r||_2 at exit.
    pub absolute_residual: f64,
}

struct Level {
    n: [usize; 3],
    periodic: [bool; 3],
    /// Face coefficients per axis on the face grids (n[a] + 1 along a).
    coef: [Vec<f64>; 3],
    /// Diagonal of K (1 on cells that are not unknowns), and its reciprocal for the smoother
    /// (a product instead of a division per cell update).
    diag: Vec<f64>,
    inv_diag: Vec<f64>,
    unknown: Vec<bool>,
    /// Unknowns away from the box sides whose six faces all carry `full` (whole open faces): the
    /// kernels take their stencil from `full` and `full_diag`, not from `coef` and `diag` (the
    /// same products summed in the same order, so bitwise the same result, with 7 fewer loads a
    /// cell). Every interior cell of a cavity; on the rig's 1 mm grid 70 % of the fine level's
    /// unknowns.
    plain: Vec<bool>,
    /// Per row (j, k), the maximal runs `lo..hi` of consecutive `plain` cells along x (every
    /// plain cell is in one), those of row r at `plain_runs[plain_run_start[r]..plain_run_start[r + 1]]`: the
    /// kernels sweep them from row slices (`PlainRun`), without a per-cell test or index check.
    plain_runs: Vec<[u32; 2]>,
    plain_run_start: Vec<u32>,
    /// Per axis, the largest face coefficient on the level (a whole open face).
    full: [f64; 3],
    /// The diagonal of a cell with six `full` faces, summed in `for_each_face` order.
    full_diag: f64,
    /// Per row (j, k): the range `lo..hi` of i that holds every unknown of the row (empty when
    /// none). The kernels skip the rest: on a device in its bounding box most rows are mostly
    /// solid.
    span: Vec<[usize; 2]>,
    /// The neighbours of the unknowns at the box sides, where `neighbour_sum` cannot take its
    /// interior branch: (neighbour, coefficient) in `for_each_face` order, zero coefficients
    /// and a cell's own periodic image left out, those of cell c at `side_start[c]..side_start[c
    /// + 1]`. A list read in order instead of six face indices recomputed and tested per sum.
    side_links: Vec<(u32, f64)>,
    side_start: Vec<u32>,
    /// For the cells with side links all of whose links carry the level's `full` coefficient
    /// and reach a neighbour at the plain offsets (a box side's whole cells, a cell beside a
    /// closed face): bit 2 a + up set where the face up (0 lower, 1 upper) along a is a link.
    /// `neighbour_sum` sums those from the strides instead of reading the list (the same
    /// products in the same order); 0 elsewhere.
    side_mask: Vec<u8>,
    x: Vec<f64>,
    b: Vec<f64>,
    r: Vec<f64>,
    /// Neighbour offsets (`offsets`).
    off: [isize; 6],
    /// Per row (j, k): bit 0 the colour parity (j + k) % 2, bit 1 `row_interior(j, k)`.
    row_flags: Vec<u8>,
    /// Which axes were coarsened to reach the next level.
    coarsened: [bool; 3],
    /// No periodic axis of odd length above 1: the neighbours of every cell have the other
    /// colour, so a half-sweep leaves its own colour's residual at zero (`residual_after_sweep`).
    two_coloured: bool,
}

/// A raw view of a buffer shared by tasks that write disjoint elements (red-black sweeps).
#[derive(Clone, Copy)]
struct SharedMut(*mut f64, usize);
// SAFETY: used only where tasks write disjoint elements and do not read what others write.
unsafe impl Sync for SharedMut {}
unsafe impl Send for SharedMut {}

impl SharedMut {
    /// SAFETY: the caller guarantees that concurrent users touch disjoint elements for writing.
    #[allow(clippy::mut_from_ref)]
    unsafe fn slice(&self) -> &mut [f64] {
        unsafe { std::slice::from_raw_parts_mut(self.0, self.1) }
    }
}

/// The face coefficients around the cells of one row (j, k) away from the box sides, on a grid
/// with at least 3 cells along every axis: the neighbour sum of `Level::neighbour_sum`'s
/// interior branch, in the same order, from slices cut once per row.
struct InteriorRow<'a> {
    cx: &'a [f64],
    cy: [&'a [f64]; 2],
    cz: [&'a [f64]; 2],
    c0: usize,
    sy: usize,
    sz: usize,
}

impl InteriorRow<'_> {
    /// For 1 <= i < nx - 1.
    #[inline(always)]
    fn sum(&self, x: &[f64], i: usize) -> f64 {
        let c = self.c0 + i;
        let mut s = 0.0;
        s += self.cx[i] * x[c - 1] + self.cx[i + 1] * x[c + 1];
        s += self.cy[0][i] * x[c - self.sy] + self.cy[1][i] * x[c + self.sy];
        s += self.cz[0][i] * x[c - self.sz] + self.cz[1][i] * x[c + self.sz];
        s
    }
}

/// The neighbour sum over the cells of one row (j, k), for the kernels that sweep it: the
/// `InteriorRow` slices where they apply, `Level::neighbour_sum` elsewhere.
struct RowStencil<'a> {
    level: &'a Level,
    row: usize,
    j: usize,
    k: usize,
    row_interior: bool,
    /// `Level::interior_row`, cut when a cell first needs it (most rows of a cavity never do:
    /// their cells are plain or at the x sides).
    fast: std::cell::OnceCell<Option<InteriorRow<'a>>>,
}

impl RowStencil<'_> {
    /// Sum of coef * x[nb] over the neighbours of cell i of the row.
    #[inline(always)]
    fn sum(&self, x: &[f64], i: usize) -> f64 {
        let l = self.level;
        let nx = l.n[0];
        let (j, k) = (self.j, self.k);
        if i >= 1 && i + 1 < nx {
            if let Some(r) = self.fast.get_or_init(|| l.interior_row(j, k)) {
                return r.sum(x, i);
            }
        }
        l.neighbour_sum(x, i, j, k, i + nx * self.row, &l.off, self.row_interior)
    }
}

/// The partial of a dot product over one row: `a . b` summed in order.
#[inline]
fn row_dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The four neighbour rows along y and z of a row, for the plain cells of the row: the
/// neighbour sum with the level's `full` coefficients, from slices cut once per row.
struct PlainRun<'a> {
    ym: &'a [f64],
    yp: &'a [f64],
    zm: &'a [f64],
    zp: &'a [f64],
    full: [f64; 3],
}

impl PlainRun<'_> {
    /// For 1 <= i < nx - 1; `x` the row's own values.
    #[inline(always)]
    fn sum(&self, x: &[f64], i: usize) -> f64 {
        let [cx, cy, cz] = self.full;
        let mut s = 0.0;
        s += cx * x[i - 1] + cx * x[i + 1];
        s += cy * self.ym[i] + cy * self.yp[i];
        s += cz * self.zm[i] + cz * self.zp[i];
        s
    }
}

#[inline]
fn face_index(n: [usize; 3], a: usize, c: [usize; 3]) -> usize {
    let mut d = n;
    d[a] += 1;
    c[0] + d[0] * (c[1] + d[1] * c[2])
}

impl Level {
    fn new(n: [usize; 3], periodic: [bool; 3], coef: [Vec<f64>; 3]) -> Level {
        let cells = n[0] * n[1] * n[2];
        let mut l = Level {
            n,
            periodic,
            coef,
            diag: vec![0.0; cells],
            inv_diag: Vec::new(),
            unknown: vec![false; cells],
            plain: vec![false; cells],
            plain_runs: Vec::new(),
            plain_run_start: vec![0; n[1] * n[2] + 1],
            full: [0.0; 3],
            full_diag: 0.0,
            span: vec![[0, 0]; n[1] * n[2]],
            side_links: Vec::new(),
            side_start: vec![0; cells + 1],
            side_mask: vec![0; cells],
            x: vec![0.0; cells],
            b: vec![0.0; cells],
            r: vec![0.0; cells],
            off: [0; 6],
            row_flags: (0..n[1] * n[2]).map(|row| ((row % n[1] + row / n[1]) % 2) as u8).collect(),
            coarsened: [false; 3],
            two_coloured: (0..3).all(|a| !periodic[a] || n[a] == 1 || n[a].is_multiple_of(2)),
        };
        // Periodic mirror faces carry the coefficient of face 0.
        for a in 0..3 {
            if periodic[a] {
                let mut d = n;
                d[a] += 1;
                for k in 0..d[2] {
                    for j in 0..d[1] {
                        for i in 0..d[0] {
                            let c = [i, j, k];
                            if c[a] == n[a] {
                                let mut c0 = c;
                                c0[a] = 0;
                                let v = l.coef[a][face_index(n, a, c0)];
                                l.coef[a][face_index(n, a, c)] = v;
                            }
                        }
                    }
                }
            }
        }
        let mut side_links = Vec::new();
        for k in 0..n[2] {
            for j in 0..n[1] {
                for i in 0..n[0] {
                    let c = i + n[0] * (j + n[1] * k);
                    let mut d = 0.0;
                    l.for_each_face([i, j, k], |coef, nb| match nb {
                        Some(nb) if nb != c => d += coef,
                        Some(_) => {}
                        None => d += 2.0 * coef,
                    });
                    l.unknown[c] = d > 0.0;
                    l.diag[c] = if d > 0.0 { d } else { 1.0 };
                    if l.unknown[c] && !l.interior_branch(i, j, k) {
                        l.for_each_face([i, j, k], |coef, nb| {
                            if let Some(nb) = nb.filter(|nb| *nb != c) {
                                side_links.push((nb as u32, coef));
                            }
                        });
                    }
                    l.side_start[c + 1] = side_links.len() as u32;
                }
            }
        }
        l.side_links = side_links;
        for (row, span) in l.span.iter_mut().enumerate() {
            let u = &l.unknown[row * n[0]..(row + 1) * n[0]];
            if let (Some(lo), Some(hi)) = (u.iter().position(|x| *x), u.iter().rposition(|x| *x)) {
                *span = [lo, hi + 1];
            }
        }
        l.inv_diag = l.diag.iter().map(|d| 1.0 / d).collect();
        l.off = l.offsets();
        for row in 0..n[1] * n[2] {
            if l.row_interior(row % n[1], row / n[1]) {
                l.row_flags[row] |= 2;
            }
        }
        l.mark_plain();
        l.mark_side_masks();
        l
    }

    /// Sets `side_mask` (after `mark_plain`, which sets `full`).
    fn mark_side_masks(&mut self) {
        let n = self.n;
        for k in 0..n[2] {
            for j in 0..n[1] {
                for i in 0..n[0] {
                    let c = i + n[0] * (j + n[1] * k);
                    if !self.unknown[c] || self.interior_branch(i, j, k) {
                        continue;
                    }
                    let cc = [i, j, k];
                    let mut mask = 0u8;
                    let mut eligible = true;
                    for a in 0..3 {
                        for up in 0..2 {
                            let mut f = cc;
                            f[a] += up;
                            let coef = self.coef[a][face_index(n, a, f)];
                            let inside = if up == 0 { cc[a] > 0 } else { cc[a] + 1 < n[a] };
                            if coef == 0.0 || (!inside && !self.periodic[a]) {
                                continue; // no link: closed, or a box side (Dirichlet when coef > 0)
                            }
                            // a link: to a neighbour in the grid with the whole coefficient, or
                            // (not eligible) a periodic wrap
                            eligible &= inside && coef == self.full[a];
                            mask |= 1 << (2 * a + up);
                        }
                    }
                    if eligible {
                        self.side_mask[c] = mask;
                    }
                }
            }
        }
    }

    /// Sets `full`, `full_diag` and `plain` (the cells where `PlainRun::sum` equals
    /// `InteriorRow::sum`), then `plain_runs`.
    fn mark_plain(&mut self) {
        let [nx, ny, nz] = self.n;
        if nx < 3 || ny < 3 || nz < 3 {
            return; // no InteriorRow on this level
        }
        for a in 0..3 {
            self.full[a] = self.coef[a].iter().copied().fold(0.0, f64::max);
        }
        if self.full.iter().any(|c| !(*c > 0.0)) {
            return;
        }
        let [cx, cy, cz] = self.full;
        self.full_diag = 0.0 + cx + cx + cy + cy + cz + cz;
        for k in 1..nz - 1 {
            for j in 1..ny - 1 {
                for i in 1..nx - 1 {
                    let c = i + nx * (j + ny * k);
                    // the lower and upper face of the cell along each axis are whole
                    let whole = (0..3).all(|a| {
                        let mut up = [i, j, k];
                        up[a] += 1;
                        let coef = &self.coef[a];
                        coef[face_index(self.n, a, [i, j, k])] == self.full[a] && coef[face_index(self.n, a, up)] == self.full[a]
                    });
                    self.plain[c] = self.unknown[c] && whole && self.diag[c] == self.full_diag;
                }
            }
        }
        self.mark_plain_runs();
    }

    /// Sets `plain_runs` from `plain`.
    fn mark_plain_runs(&mut self) {
        let nx = self.n[0];
        self.plain_runs.clear();
        for (row, p) in self.plain.chunks(nx).enumerate() {
            let mut i = 0;
            while i < nx {
                if !p[i] {
                    i += 1;
                    continue;
                }
                let lo = i;
                while i < nx && p[i] {
                    i += 1;
                }
                self.plain_runs.push([lo as u32, i as u32]);
            }
            self.plain_run_start[row + 1] = self.plain_runs.len() as u32;
        }
    }

    /// Splits the span of row `row` into its plain runs (`true`) and the stretches between them
    /// (`false`), in order: `f(lo, hi, is_run)`.
    #[inline(always)]
    fn row_segments(&self, row: usize, mut f: impl FnMut(usize, usize, bool)) {
        let [lo, hi] = self.span[row];
        let mut i = lo;
        for &[a, e] in &self.plain_runs[self.plain_run_start[row] as usize..self.plain_run_start[row + 1] as usize] {
            let (a, e) = (a as usize, e as usize);
            if a > i {
                f(i, a, false);
            }
            f(a, e, true);
            i = e;
        }
        if hi > i {
            f(i, hi, false);
        }
    }

    /// Row `row` of `x` (a row with plain runs, away from the box sides) and its neighbour rows.
    #[inline(always)]
    fn plain_run<'a>(&self, x: &'a [f64], row: usize) -> (&'a [f64], PlainRun<'a>) {
        let nx = self.n[0];
        let c0 = nx * row;
        let (below, rest) = x.split_at(c0);
        let (own, above) = rest.split_at(nx);
        (own, self.plain_run_around(below, above))
    }

    /// `plain_run` for an update in place: the row mutable, its neighbours read.
    #[inline(always)]
    fn plain_run_mut<'a>(&self, x: &'a mut [f64], row: usize) -> (&'a mut [f64], PlainRun<'a>) {
        let nx = self.n[0];
        let c0 = nx * row;
        let (below, rest) = x.split_at_mut(c0);
        let (own, above) = rest.split_at_mut(nx);
        (own, self.plain_run_around(below, above))
    }

    /// The neighbour rows of a row from the cells `below` it and those `above` it.
    #[inline(always)]
    fn plain_run_around<'a>(&self, below: &'a [f64], above: &'a [f64]) -> PlainRun<'a> {
        let nx = self.n[0];
        let (sy, sz, c0) = (nx, nx * self.n[1], below.len());
        PlainRun {
            ym: &below[c0 - sy..c0 - sy + nx],
            zm: &below[c0 - sz..c0 - sz + nx],
            yp: &above[sy - nx..sy],
            zp: &above[sz - nx..sz],
            full: self.full,
        }
    }

    fn cells(&self) -> usize {
        self.n[0] * self.n[1] * self.n[2]
    }

    /// Calls `f(coef, neighbour)` for the six faces of cell `c`; `None` is a boundary face
    /// (Dirichlet when its coefficient is non-zero).
    #[inline]
    fn for_each_face(&self, c: [usize; 3], mut f: impl FnMut(f64, Option<usize>)) {
        let n = self.n;
        for a in 0..3 {
            let stride = match a {
                0 => 1,
                1 => n[0],
                _ => n[0] * n[1],
            };
            let ci = c[0] + n[0] * (c[1] + n[1] * c[2]);
            // lower face
            let lo = self.coef[a][face_index(n, a, c)];
            if lo != 0.0 {
                let nb = if c[a] > 0 {
                    Some(ci - stride)
                } else if self.periodic[a] {
                    Some(ci + (n[a] - 1) * stride)
                } else {
                    None
                };
                f(lo, nb);
            }
            let mut cu = c;
            cu[a] += 1;
            let hi = self.coef[a][face_index(n, a, cu)];
            if hi != 0.0 {
                let nb = if c[a] + 1 < n[a] {
                    Some(ci + stride)
                } else if self.periodic[a] {
                    Some(ci - (n[a] - 1) * stride)
                } else {
                    None
                };
                f(hi, nb);
            }
        }
    }

    /// Neighbour offsets (-x, +x, -y, +y, -z, +z) for cells away from the box sides; an axis
    /// with one cell gets offset 0 (its coefficients are 0: the neighbour is the cell itself).
    fn offsets(&self) -> [isize; 6] {
        let [nx, ny, _] = self.n;
        let s = [1isize, nx as isize, (nx * ny) as isize];
        let mut o = [0isize; 6];
        for a in 0..3 {
            if self.n[a] > 1 {
                o[2 * a] = -s[a];
                o[2 * a + 1] = s[a];
            }
        }
        o
    }

    /// True when every cell of row (j, k) away from the x sides has all six neighbours at the
    /// plain offsets.
    #[inline]
    fn row_interior(&self, j: usize, k: usize) -> bool {
        let ok = |x: usize, n: usize| n == 1 || (x >= 1 && x + 1 < n);
        ok(j, self.n[1]) && ok(k, self.n[2])
    }

    /// The stencil of row (j, k) for its cells away from the x sides, where `InteriorRow::sum` applies.
    fn interior_row(&self, j: usize, k: usize) -> Option<InteriorRow<'_>> {
        let [nx, ny, nz] = self.n;
        if nx < 3 || ny < 3 || nz < 3 || self.row_flags[j + ny * k] & 2 == 0 {
            return None;
        }
        let row = j + ny * k;
        let fx = (nx + 1) * row;
        let fy = nx * (j + (ny + 1) * k);
        let c0 = nx * row;
        let sz = nx * ny;
        Some(InteriorRow {
            cx: &self.coef[0][fx..fx + nx + 1],
            cy: [&self.coef[1][fy..fy + nx], &self.coef[1][fy + nx..fy + 2 * nx]],
            cz: [&self.coef[2][c0..c0 + nx], &self.coef[2][c0 + sz..c0 + sz + nx]],
            c0,
            sy: nx,
            sz,
        })
    }

    /// The neighbour sums of row (j, k).
    fn row_stencil(&self, row: usize) -> RowStencil<'_> {
        let (j, k) = (row % self.n[1], row / self.n[1]);
        RowStencil { level: self, row, j, k, row_interior: self.row_flags[row] & 2 != 0, fast: std::cell::OnceCell::new() }
    }

    /// Sum of coef * x[nb] over the neighbours of cell (i, j, k) (index c); `row_interior` is
    /// `self.row_interior(j, k)`.
    #[inline]
    fn neighbour_sum(&self, x: &[f64], i: usize, j: usize, k: usize, c: usize, off: &[isize; 6], row_interior: bool) -> f64 {
        let [nx, ny, nz] = self.n;
        if row_interior && Self::interior_x(i, nx) {
            // faces of the cell on the three face grids, read where they lie (no wrap needed)
            let mut s = 0.0;
            if nx > 1 {
                let fx = i + (nx + 1) * (j + ny * k);
                s += self.coef[0][fx] * x[c - 1] + self.coef[0][fx + 1] * x[c + 1];
            }
            if ny > 1 {
                let fy = i + nx * (j + (ny + 1) * k);
                s += self.coef[1][fy] * x[(c as isize + off[2]) as usize] + self.coef[1][fy + nx] * x[(c as isize + off[3]) as usize];
            }
            if nz > 1 {
                let fz = c;
                s += self.coef[2][fz] * x[(c as isize + off[4]) as usize]
                    + self.coef[2][fz + nx * ny] * x[(c as isize + off[5]) as usize];
            }
            s
        } else {
            let mut s = 0.0;
            let mask = self.side_mask[c];
            if mask != 0 {
                // the links of `side_links`, in its order (-x, +x, -y, +y, -z, +z)
                let stride = [1, nx, nx * ny];
                for a in 0..3 {
                    if mask & (1 << (2 * a)) != 0 {
                        s += self.full[a] * x[c - stride[a]];
                    }
                    if mask & (2 << (2 * a)) != 0 {
                        s += self.full[a] * x[c + stride[a]];
                    }
                }
                return s;
            }
            for (nb, coef) in &self.side_links[self.side_start[c] as usize..self.side_start[c + 1] as usize] {
                s += coef * x[*nb as usize];
            }
            s
        }
    }

    /// True when `neighbour_sum` takes its interior branch at cell (i, j, k).
    fn interior_branch(&self, i: usize, j: usize, k: usize) -> bool {
        self.row_interior(j, k) && Self::interior_x(i, self.n[0])
    }

    #[inline]
    fn interior_x(i: usize, nx: usize) -> bool {
        nx == 1 || (i >= 1 && i + 1 < nx)
    }

    /// out = K x.
    fn apply(&self, x: &[f64], out: &mut [f64]) {
        for_rows(out, self.n[0], |row, o| self.apply_row(x, row, o));
    }

    /// Row `row` of K x into `o`.
    #[inline]
    fn apply_row(&self, x: &[f64], row: usize, o: &mut [f64]) {
        let nx = self.n[0];
        let [lo, hi] = self.span[row];
        let xr = &x[nx * row..nx * (row + 1)];
        // outside the span no cell is an unknown: the identity rows
        o[..lo].copy_from_slice(&xr[..lo]);
        o[hi..].copy_from_slice(&xr[hi..]);
        if lo >= hi {
            return; // a row with no unknown (most of a solid region): no stencil to cut
        }
        let stencil = self.row_stencil(row);
        self.row_segments(row, |a, e, is_run| {
            if is_run {
                let (xr, run) = self.plain_run(x, row);
                for (i, o) in o.iter_mut().enumerate().take(e).skip(a) {
                    *o = self.full_diag * xr[i] - run.sum(xr, i);
                }
                return;
            }
            for i in a..e {
                let c = i + nx * row;
                o[i] = if self.unknown[c] {
                    self.diag[c] * x[c] - stencil.sum(x, i)
                } else {
                    x[c]
                };
            }
        });
    }

    /// Calls `f(start, hi, is_run, stencil)` for the stretches of the span of row `row` in order,
    /// `start` the first i of the stretch of `colour` ((i + j + k) % 2), whose cells are every
    /// other i of `start..hi`: the row's plain runs (`is_run`) and the stretches between them,
    /// `stencil` the row's neighbour sums.
    #[inline(always)]
    fn colour_segments(&self, row: usize, colour: usize, mut f: impl FnMut(usize, usize, bool, &RowStencil)) {
        let [lo, hi] = self.span[row];
        if lo >= hi {
            return;
        }
        let stencil = self.row_stencil(row);
        let parity = colour + usize::from(self.row_flags[row] & 1);
        self.row_segments(row, |a, e, is_run| f(a + (parity + a) % 2, e, is_run, &stencil));
    }

    /// r = b - K x.
    fn residual(&mut self) {
        let mut r = std::mem::take(&mut self.r);
        self.apply(&self.x, &mut r);
        let b = &self.b;
        for_each(&mut r, |c, ri| *ri = b[c] - *ri);
        self.r = r;
    }

    /// r = b - K x right after a half-sweep of colour `last`. That sweep solved the rows of its
    /// cells for their own values, so their residual is zero (up to round-off, which is left
    /// out): only the other colour's rows are computed, half the work of `residual`. With an odd
    /// periodic axis the colours touch and the whole residual is computed.
    fn residual_after_sweep(&mut self, last: usize) {
        if !self.two_coloured {
            return self.residual();
        }
        let nx = self.n[0];
        let mut r = std::mem::take(&mut self.r);
        let this = &*self;
        let (x, b) = (&this.x, &this.b);
        for_rows(&mut r, nx, |row, o| {
            o.fill(0.0);
            this.colour_segments(row, 1 - last, |start, hi, is_run, stencil| {
                if is_run {
                    let (xr, run) = this.plain_run(x, row);
                    let br = &b[nx * row..nx * (row + 1)];
                    for i in (start..hi).step_by(2) {
                        o[i] = br[i] - (this.full_diag * xr[i] - run.sum(xr, i));
                    }
                    return;
                }
                for i in (start..hi).step_by(2) {
                    let c = i + nx * row;
                    if this.unknown[c] {
                        o[i] = b[c] - (this.diag[c] * x[c] - stencil.sum(x, i));
                    }
                }
            });
        });
        self.r = r;
    }

    /// `x = 0` followed by `half_sweep(colour)`, in one pass without the neighbour sums (they
    /// are all zero): the unknowns of `colour` get b / diag, every other cell 0.
    fn half_sweep_from_zero(&mut self, colour: usize) {
        let nx = self.n[0];
        let (b, unknown, inv_diag) = (&self.b, &self.unknown, &self.inv_diag);
        let (span, row_flags) = (&self.span, &self.row_flags);
        for_rows(&mut self.x, nx, |row, xr| {
            xr.fill(0.0);
            // the unknowns lie in the row's span; the first i of `colour` there
            let [lo, hi] = span[row];
            for i in (lo + (colour + usize::from(row_flags[row] & 1) + lo) % 2..hi).step_by(2) {
                let c = i + nx * row;
                if unknown[c] {
                    xr[i] = b[c] * inv_diag[c];
                }
            }
        });
    }

    /// `sweeps` symmetric-order red-black sweeps (red then black) from x = 0.
    fn smooth_from_zero(&mut self, sweeps: usize) {
        if sweeps == 0 {
            self.x.fill(0.0);
            return;
        }
        self.half_sweep_from_zero(0);
        self.half_sweep(1);
        for _ in 1..sweeps {
            self.half_sweep(0);
            self.half_sweep(1);
        }
    }

    /// One red-black half-sweep of colour `colour` ((i + j + k) % 2), in place: the cells of one
    /// colour depend only on cells of the other, so the rows can be updated concurrently.
    fn half_sweep(&mut self, colour: usize) {
        let nx = self.n[0];
        let x = SharedMut(self.x.as_mut_ptr(), self.x.len());
        let this = &*self;
        let rows = this.n[1] * this.n[2];
        let inv_full_diag = 1.0 / this.full_diag;
        let body = |row: usize| {
            // SAFETY: this task writes only cells of `colour` in row `row` and reads only cells of
            // the other colour (the neighbours) and its own cell; no two tasks write the same cell
            // and no task reads a cell that another task writes in this half-sweep.
            let xs = unsafe { x.slice() };
            this.colour_segments(row, colour, |start, hi, is_run, stencil| {
                if is_run {
                    let (xr, run) = this.plain_run_mut(xs, row);
                    let br = &this.b[nx * row..nx * (row + 1)];
                    for i in (start..hi).step_by(2) {
                        xr[i] = (br[i] + run.sum(xr, i)) * inv_full_diag;
                    }
                    return;
                }
                for i in (start..hi).step_by(2) {
                    let c = i + nx * row;
                    if this.unknown[c] {
                        xs[c] = (this.b[c] + stencil.sum(xs, i)) * this.inv_diag[c];
                    }
                }
            });
        };
        if super::par::serial(this.cells()) {
            (0..rows).for_each(body);
        } else {
            use rayon::prelude::*;
            (0..rows).into_par_iter().with_min_len((4096 / nx).max(1)).for_each(body);
        }
    }

    fn coarse_dims(&self) -> Option<[usize; 3]> {
        let mut nc = self.n;
        let mut any = false;
        for a in 0..3 {
            let n = self.n[a];
            // An odd count coarsens too (its last coarse cell has one child); a periodic axis
            // needs pairs all the way round.
            let coarsens = if self.periodic[a] { n % 2 == 0 && n >= 4 } else { n >= 3 };
            if coarsens {
                nc[a] = n.div_ceil(2);
                any = true;
            }
        }
        if any && self.cells() > 8 { Some(nc) } else { None }
    }
}

/// MG-preconditioned CG for `K x = b` on one grid; buffers sized once.
pub struct PoissonSolver {
    levels: Vec<Level>,
    singular: bool,
    r: Vec<f64>,
    z: Vec<f64>,
    p: Vec<f64>,
    q: Vec<f64>,
    partial: Vec<f64>,
    n_unknown: usize,
}

impl PoissonSolver {
    /// `coef[a]`: non-negative face coefficients on the face grids of axis a (boundary faces of a
    /// non-periodic axis: the Dirichlet coefficient, 0 where the normal gradient is zero).
    pub fn new(n: [usize; 3], periodic: [bool; 3], coef: [Vec<f64>; 3]) -> PoissonSolver {
        let mut levels = vec![Level::new(n, periodic, coef)];
        while let Some(nc) = levels.last().unwrap().coarse_dims() {
            let fine = levels.last_mut().unwrap();
            for a in 0..3 {
                fine.coarsened[a] = nc[a] != fine.n[a];
            }
            let fine = levels.last().unwrap();
            let cr = fine.coarsened;
            let mut coarse_coef: [Vec<f64>; 3] = Default::default();
            for a in 0..3 {
                let mut d = nc;
                d[a] += 1;
                let mut cc = vec![0.0; d[0] * d[1] * d[2]];
                let factor = if cr[a] { 0.5 } else { 1.0 };
                for k in 0..d[2] {
                    for j in 0..d[1] {
                        for i in 0..d[0] {
                            let cf = [i, j, k];
                            let mut s = 0.0;
                            // children along the tangential axes
                            let span = |b: usize| if b != a && cr[b] { 2 } else { 1 };
                            for dk in 0..span(2) {
                                for dj in 0..span(1) {
                                    for di in 0..span(0) {
                                        let off = [di, dj, dk];
                                        let mut c = [0; 3];
                                        for b in 0..3 {
                                            c[b] = if cr[b] { 2 * cf[b] + off[b] } else { cf[b] };
                                        }
                                        // an odd count: the last coarse cell's missing
                                        // tangential child, and its upper face is face n
                                        if (0..3).any(|b| b != a && c[b] >= fine.n[b]) {
                                            continue;
                                        }
                                        c[a] = c[a].min(fine.n[a]);
                                        s += fine.coef[a][face_index(fine.n, a, c)];
                                    }
                                }
                            }
                            cc[face_index(nc, a, cf)] = factor * s;
                        }
                    }
                }
                coarse_coef[a] = cc;
            }
            let coarse = Level::new(nc, periodic, coarse_coef);
            levels.push(coarse);
        }
        let fine = &levels[0];
        let cells = fine.cells();
        let mut has_dirichlet = false;
        for a in 0..3 {
            if periodic[a] {
                continue;
            }
            let mut d = n;
            d[a] += 1;
            for k in 0..d[2] {
                for j in 0..d[1] {
                    for i in 0..d[0] {
                        let c = [i, j, k];
                        if (c[a] == 0 || c[a] == n[a]) && fine.coef[a][face_index(n, a, c)] > 0.0 {
                            has_dirichlet = true;
                        }
                    }
                }
            }
        }
        let n_unknown = fine.unknown.iter().filter(|u| **u).count();
        PoissonSolver {
            singular: !has_dirichlet,
            r: vec![0.0; cells],
            z: vec![0.0; cells],
            p: vec![0.0; cells],
            q: vec![0.0; cells],
            partial: vec![0.0; n[1] * n[2]],
            levels,
            n_unknown,
        }
    }

    /// Number of multigrid levels (including the finest).
    pub fn level_count(&self) -> usize {
        self.levels.len()
    }

    /// True when K is singular (no Dirichlet face).
    pub fn is_singular(&self) -> bool {
        self.singular
    }

    pub fn is_unknown(&self, cell: usize) -> bool {
        self.levels[0].unknown[cell]
    }

    /// a . b, deterministic: per-row partial sums (`row_dot`) added in row order.
    fn dot(partial: &mut [f64], nx: usize, a: &[f64], b: &[f64]) -> f64 {
        for_each(partial, |row, s| {
            let lo = row * nx;
            *s = row_dot(&a[lo..lo + nx], &b[lo..lo + nx]);
        });
        partial.iter().sum()
    }

    /// Where K is singular, the mean over the unknowns of r (`which` 0) or z (1); else None.
    fn singular_mean(&mut self, which: usize) -> Option<f64> {
        if !self.singular || self.n_unknown == 0 {
            return None;
        }
        let unknown = &self.levels[0].unknown;
        let v = if which == 0 { &self.r } else { &self.z };
        let nx = self.levels[0].n[0];
        // deterministic: per-row partial sums in row order
        for_each(&mut self.partial, |row, s| {
            let lo = row * nx;
            *s = (lo..lo + nx).filter(|c| unknown[*c]).map(|c| v[c]).sum();
        });
        Some(self.partial.iter().sum::<f64>() / self.n_unknown as f64)
    }

    /// Projects r onto the range of a singular K (removes its mean over the unknowns).
    fn remove_mean_r(&mut self) {
        if let Some(mean) = self.singular_mean(0) {
            let unknown = &self.levels[0].unknown;
            for_each(&mut self.r, |c, x| {
                if unknown[c] {
                    *x -= mean
                }
            });
        }
    }

    /// Projects z as `remove_mean_r` does r, and returns r . z, in one pass over z (the same
    /// values as the two passes).
    fn remove_mean_z_dot_r(&mut self) -> f64 {
        let mean = self.singular_mean(1);
        let (nx, unknown, r) = (self.levels[0].n[0], &self.levels[0].unknown, &self.r);
        for_rows_and(&mut self.z, nx, &mut self.partial, |row, zr, s| {
            let lo = row * nx;
            if let Some(mean) = mean {
                for (z, u) in zr.iter_mut().zip(&unknown[lo..lo + nx]) {
                    if *u {
                        *z -= mean
                    }
                }
            }
            *s = row_dot(&r[lo..lo + nx], zr);
        });
        self.partial.iter().sum()
    }

    /// z = M^{-1} r by one V-cycle from zero.
    fn precondition(&mut self, sweeps: usize) {
        std::mem::swap(&mut self.levels[0].b, &mut self.r);
        Self::vcycle(&mut self.levels, 0, sweeps);
        std::mem::swap(&mut self.levels[0].b, &mut self.r);
        // the next V-cycle overwrites every x of the level (`smooth_from_zero`)
        std::mem::swap(&mut self.z, &mut self.levels[0].x);
    }

    fn vcycle(levels: &mut [Level], l: usize, sweeps: usize) {
        let last = l + 1 == levels.len();
        let (head, tail) = levels.split_at_mut(l + 1);
        let lv = &mut head[l];
        if last {
            let m = 2 * lv.n.iter().max().copied().unwrap_or(1).max(4);
            lv.smooth_from_zero(m);
            for _ in 0..m {
                lv.half_sweep(1);
                lv.half_sweep(0);
            }
            return;
        }
        lv.smooth_from_zero(sweeps);
        if sweeps > 0 {
            lv.residual_after_sweep(1);
        } else {
            lv.residual();
        }
        let co = &mut tail[0];
        let cr = lv.coarsened;
        let nf = lv.n;
        let nc = co.n;
        // The coarse cell of fine coordinate x along axis b, and the first coarse cell of fine row
        // `row`'s coarse row.
        let coarse = move |b: usize, x: usize| if cr[b] { x / 2 } else { x };
        let coarse_row = move |row: usize| nc[0] * (coarse(1, row % nf[1]) + nc[1] * coarse(2, row / nf[1]));
        co.b.iter_mut().for_each(|v| *v = 0.0);
        // The residual is zero outside the unknowns, so only the rows' spans are summed.
        for (row, &[lo, hi]) in lv.span.iter().enumerate() {
            let base = coarse_row(row);
            for i in lo..hi {
                co.b[base + coarse(0, i)] += lv.r[i + nf[0] * row];
            }
        }
        for (c, u) in co.unknown.iter().enumerate() {
            if !u {
                co.b[c] = 0.0;
            }
        }
        Self::vcycle(tail, 0, sweeps);
        let co = &tail[0];
        let xc = &co.x;
        for_rows(&mut lv.x, nf[0], |row, xr| {
            let base = coarse_row(row);
            for (i, x) in xr.iter_mut().enumerate() {
                *x += xc[base + coarse(0, i)];
            }
        });
        let unknown = &lv.unknown;
        lv.x.iter_mut().zip(unknown).for_each(|(x, u)| {
            if !u {
                *x = 0.0
            }
        });
        for _ in 0..sweeps {
            lv.half_sweep(1);
            lv.half_sweep(0);
        }
    }

    /// Solves `K x = b`; `b` is modified (projected onto the range when K is singular, zeroed on
    /// cells that are not unknowns). `x` is the initial guess (set to zero on cells that are not
    /// unknowns and where not finite) and is overwritten with the solution.
    pub fn solve(&mut self, b: &mut [f64], x: &mut [f64], params: &PoissonParams) -> Result<PoissonReport, FluidError> {
        let nx = self.levels[0].n[0];
        for (c, bi) in b.iter_mut().enumerate() {
            if !self.levels[0].unknown[c] {
                *bi = 0.0;
            }
        }
        self.r.copy_from_slice(b);
        self.remove_mean_r();
        b.copy_from_slice(&self.r);
        let b_norm = Self::dot(&mut self.partial, nx, &self.r, &self.r).sqrt();
        let target = (params.relative_tolerance * b_norm).max(params.absolute_tolerance);
        let rel = |rn: f64| if b_norm > 0.0 { rn / b_norm } else { 0.0 };
        // Warm start from the x passed in (the last solve's solution, for the step's pressure
        // correction): r = b - K x. The stopping test stays against ||b||, so the warm start
        // changes the work, not the tolerance.
        let unknown = &self.levels[0].unknown;
        for_each(x, |c, v| {
            if !unknown[c] || !v.is_finite() {
                *v = 0.0;
            }
        });
        self.levels[0].apply(x, &mut self.q);
        let q = &self.q;
        for_each(&mut self.r, |c, r| *r -= q[c]);
        self.remove_mean_r();
        let mut r_norm = Self::dot(&mut self.partial, nx, &self.r, &self.r).sqrt();
        if r_norm <= target {
            return Ok(PoissonReport { iterations: 0, relative_residual: rel(r_norm), absolute_residual: r_norm });
        }
        self.precondition(params.smoothing_sweeps);
        let mut rz = self.remove_mean_z_dot_r();
        self.p.copy_from_slice(&self.z);
        for it in 1..=params.max_iterations {
            // q = K p and p . q, r -= alpha q and r . r: each pair in one pass
            let (l0, p) = (&self.levels[0], &self.p);
            for_rows_and(&mut self.q, nx, &mut self.partial, |row, o, s| {
                l0.apply_row(p, row, o);
                *s = row_dot(&p[row * nx..(row + 1) * nx], o);
            });
            let pq: f64 = self.partial.iter().sum();
            if !(pq > 0.0) {
                break;
            }
            let alpha = rz / pq;
            let (p, q) = (&self.p, &self.q);
            for_each(x, |c, x| *x += alpha * p[c]);
            for_rows_and(&mut self.r, nx, &mut self.partial, |row, rr, s| {
                for (r, q) in rr.iter_mut().zip(&q[row * nx..(row + 1) * nx]) {
                    *r -= alpha * q;
                }
                *s = row_dot(rr, rr);
            });
            r_norm = self.partial.iter().sum::<f64>().sqrt();
            if r_norm <= target {
                return Ok(PoissonReport { iterations: it, relative_residual: rel(r_norm), absolute_residual: r_norm });
            }
            self.precondition(params.smoothing_sweeps);
            let rz_new = self.remove_mean_z_dot_r();
            let beta = rz_new / rz;
            rz = rz_new;
            let z = &self.z;
            for_each(&mut self.p, |c, p| *p = z[c] + beta * *p);
        }
        Err(FluidError::NoConvergence { residual: rel(r_norm), iterations: params.max_iterations })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 9 x 8 x 7 level with whole faces (coefficient 1 along x, 0.5 along y and z, as on a
    /// coarse level coarsened along some axes only), a cut face and a closed cell inside.
    fn level() -> Level {
        let n = [9, 8, 7];
        let mut coef: [Vec<f64>; 3] = Default::default();
        for (a, value) in [1.0, 0.5, 0.5].into_iter().enumerate() {
            let mut d = n;
            d[a] += 1;
            coef[a] = vec![value; d[0] * d[1] * d[2]];
        }
        coef[0][face_index(n, 0, [4, 3, 3])] = 0.3; // a cut face
        for a in 0..3 {
            // cell (6, 5, 4) closed on all six faces
            let mut hi = [6, 5, 4];
            hi[a] += 1;
            coef[a][face_index(n, a, [6, 5, 4])] = 0.0;
            coef[a][face_index(n, a, hi)] = 0.0;
        }
        Level::new(n, [false; 3], coef)
    }

    /// Law: the plain-cell stencil (constant coefficients) is the general stencil on the cells it
    /// marks, and a side cell's masked sum is its link list's: `apply` and a red-black sweep give
    /// bitwise the same values with and without the marks and masks. Tolerance: none (the same products, summed in the same order). Also: only interior
    /// cells with six whole faces are marked.
    #[test]
    fn plain_cells_give_bitwise_the_general_stencil() {
        let mut plain = level();
        let n = plain.n;
        let cell = |i: usize, j: usize, k: usize| i + n[0] * (j + n[1] * k);
        assert!(plain.plain[cell(2, 2, 2)]);
        assert!(!plain.plain[cell(0, 2, 2)], "a cell on a box side");
        assert!(!plain.plain[cell(3, 3, 3)] && !plain.plain[cell(4, 3, 3)], "the two cells of the cut face");
        assert!(!plain.plain[cell(6, 5, 4)] && !plain.unknown[cell(6, 5, 4)], "the closed cell");
        assert!(!plain.plain[cell(5, 5, 4)], "a neighbour of the closed cell");
        let marked = plain.plain.iter().filter(|p| **p).count();
        assert_eq!(marked, 7 * 6 * 5 - 2 - 7, "interior cells less the cut face's two and the closed cell's seven");
        let mut general = level();
        general.plain.iter_mut().for_each(|p| *p = false);
        general.mark_plain_runs();
        assert!(general.plain_runs.is_empty() && !plain.plain_runs.is_empty());
        // the side cells from their link lists, not from the masks
        general.side_mask.fill(0);
        let masked = plain.side_mask.iter().filter(|m| **m != 0).count();
        assert!(masked > 0 && masked < n[0] * n[1] * n[2] - marked, "{masked} side cells masked");
        let x: Vec<f64> = (0..plain.cells()).map(|c| ((c * 7919) % 1000) as f64 / 997.0 - 0.4).collect();
        let (mut a, mut b) = (vec![0.0; x.len()], vec![0.0; x.len()]);
        plain.apply(&x, &mut a);
        general.apply(&x, &mut b);
        assert!(a.iter().zip(&b).all(|(p, q)| p.to_bits() == q.to_bits()), "apply differs");
        for l in [&mut plain, &mut general] {
            l.b.copy_from_slice(&x);
            l.x.iter_mut().enumerate().for_each(|(c, v)| *v = (c % 13) as f64 * 0.1);
            l.half_sweep(0);
            l.half_sweep(1);
        }
        assert!(plain.x.iter().zip(&general.x).all(|(p, q)| p.to_bits() == q.to_bits()), "sweep differs");
    }
}
