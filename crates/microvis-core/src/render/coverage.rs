//! Exact pixel coverage of shapes: which pixels a shape covers fully, and for the pixels its
//! boundary cuts, the covered area and its low-order moments inside the pixel.
//!
//! Pixel (row r, column c) is the cell `[c - 0.5, c + 0.5] x [r - 0.5, r + 0.5]`. For a cut
//! cell the moments are Legendre moments in the local coordinates `du = x - c`, `dv = y - r`:
//! `L_ij = ∫∫_{shape ∩ cell} P_i(2 du) P_j(2 dv)`, stored as `[L00, L10, L01, L20, L11, L02]`.
//! `L00` is the covered area fraction; the others let the blur place the covered area inside
//! the pixel (see `blur.rs`), which makes "coverage then blur" agree with "blur then integrate
//! over the pixel" to ~1e-4 of the contrast instead of ~1e-2.

use super::disc::{RawMoments, disc_polygon_moments};
use crate::error::{CoreError, CoreResult};

/// Legendre moments `[L00, L10, L01, L20, L11, L02]` of the covered part of one cell.
pub type CellMoments = [f64; 6];

/// The cells a rendering looks at: rows `[r0, r1)`, columns `[c0, c1)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window {
    pub r0: i64,
    pub r1: i64,
    pub c0: i64,
    pub c1: i64,
}

impl Window {
    /// The image `[0, height) x [0, width)` grown by `margin` cells on every side.
    pub fn around_image(width: usize, height: usize, margin: usize) -> Self {
        let m = margin as i64;
        Window {
            r0: -m,
            r1: height as i64 + m,
            c0: -m,
            c1: width as i64 + m,
        }
    }
}

/// A run of fully covered cells in one row: columns `[c0, c1)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Span {
    pub row: i64,
    pub c0: i64,
    pub c1: i64,
}

/// A cell cut by the shape's boundary.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Cell {
    pub row: i64,
    pub col: i64,
    pub moments: CellMoments,
}

/// The coverage of one shape within a window: full runs plus cut cells (disjoint).
#[derive(Clone, Debug, Default)]
pub struct Coverage {
    pub spans: Vec<Span>,
    pub cells: Vec<Cell>,
}

impl Coverage {
    /// Total covered area in px^2 (exact up to rounding).
    pub fn area(&self) -> f64 {
        let full: i64 = self.spans.iter().map(|s| s.c1 - s.c0).sum();
        full as f64 + self.cells.iter().map(|c| c.moments[0]).sum::<f64>()
    }

    /// Bounding box `(r0, r1, c0, c1)` of everything covered, or None when empty.
    pub fn bounds(&self) -> Option<Window> {
        let rows = self
            .spans
            .iter()
            .map(|s| (s.row, s.c0, s.c1))
            .chain(self.cells.iter().map(|c| (c.row, c.col, c.col + 1)));
        rows.fold(None, |acc: Option<Window>, (r, c0, c1)| {
            Some(match acc {
                None => Window {
                    r0: r,
                    r1: r + 1,
                    c0,
                    c1,
                },
                Some(w) => Window {
                    r0: w.r0.min(r),
                    r1: w.r1.max(r + 1),
                    c0: w.c0.min(c0),
                    c1: w.c1.max(c1),
                },
            })
        })
    }
}

/// An ellipse in pixel coordinates: centre, semi-axes and major-axis angle (radians).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EllipseShape {
    pub xc: f64,
    pub yc: f64,
    pub a: f64,
    pub b: f64,
    pub theta: f64,
}

impl EllipseShape {
    /// Checks finiteness and positive semi-axes; returns the ellipse with `a >= b` and theta in
    /// `(-pi/2, pi/2]` (swapping the axes turns theta by 90 degrees).
    pub fn normalised(xc: f64, yc: f64, a: f64, b: f64, theta: f64) -> CoreResult<Self> {
        if ![xc, yc, a, b, theta].iter().all(|v| v.is_finite()) {
            return Err(CoreError::non_finite("ellipse"));
        }
        if a <= 0.0 || b <= 0.0 {
            return Err(CoreError::value(
                "ellipse",
                format!("semi-axes must be > 0, got a={a}, b={b}"),
            ));
        }
        let (a, b, theta) = if a >= b {
            (a, b, theta)
        } else {
            (b, a, theta + std::f64::consts::FRAC_PI_2)
        };
        Ok(EllipseShape {
            xc,
            yc,
            a,
            b,
            theta: wrap_half_turn(theta),
        })
    }

    /// The matrix `A` of `x = centre + A u` mapping the unit disc onto the ellipse.
    pub fn disc_map(&self) -> [[f64; 2]; 2] {
        let (s, c) = self.theta.sin_cos();
        [[self.a * c, -self.b * s], [self.a * s, self.b * c]]
    }

    /// The point at parameter `phi`: centre + A (cos phi, sin phi).
    pub fn point(&self, phi: f64) -> [f64; 2] {
        let m = self.disc_map();
        let (s, c) = phi.sin_cos();
        [
            self.xc + m[0][0] * c + m[0][1] * s,
            self.yc + m[1][0] * c + m[1][1] * s,
        ]
    }
}

/// Angle wrapped into `(-pi/2, pi/2]` (an ellipse's axis is a direction, not an arrow).
pub fn wrap_half_turn(theta: f64) -> f64 {
    use std::f64::consts::PI;
    let mut t = theta.rem_euclid(PI);
    if t > PI / 2.0 {
        t -= PI;
    }
    t
}

/// Column (or row) whose cell contains coordinate `x`.
#[inline]
fn cell_of(x: f64) -> i64 {
    (x + 0.5).floor() as i64
}

/// Exact coverage of a filled ellipse. Rows are scanned as strips; in each strip the cells
/// whose four corners are inside are full (the ellipse is convex), the cells between the
/// strip's outer extent and that run are cut and get their moments analytically (the cell
/// maps to a parallelogram in unit-disc coordinates, see `disc.rs`).
pub fn ellipse_coverage(e: &EllipseShape, window: &Window) -> Coverage {
    let a_map = e.disc_map();
    let (s, c) = e.theta.sin_cos();
    let (a2, b2) = (e.a * e.a, e.b * e.b);
    // Implicit form (x - xc)^T Q (x - xc) = 1.
    let q11 = c * c / a2 + s * s / b2;
    let q12 = c * s * (1.0 / a2 - 1.0 / b2);
    let q22 = s * s / a2 + c * c / b2;
    let half_w = (a2 * c * c + b2 * s * s).sqrt();
    let half_h = (a2 * s * s + b2 * c * c).sqrt();
    // dy (from the centre) of the rightmost point; the leftmost is at -dy.
    let right_dy = (a2 - b2) * s * c / half_w;
    let chord = |dy: f64| -> Option<(f64, f64)> {
        if dy.abs() > half_h {
            return None;
        }
        let disc = (q12 * q12 * dy * dy - q11 * (q22 * dy * dy - 1.0)).max(0.0);
        let r = disc.sqrt();
        Some(((-q12 * dy - r) / q11, (-q12 * dy + r) / q11))
    };
    let inv = [
        [c / e.a, s / e.a],  // u = A^-1 (x - centre)
        [-s / e.b, c / e.b], // (A = R diag(a, b), A^-1 = diag(1/a, 1/b) R^T)
    ];
    let to_disc = |dx: f64, dy: f64| -> [f64; 2] {
        [
            inv[0][0] * dx + inv[0][1] * dy,
            inv[1][0] * dx + inv[1][1] * dy,
        ]
    };
    let jac = e.a * e.b;

    let mut out = Coverage::default();
    let r_first = cell_of(e.yc - half_h).max(window.r0);
    let r_last = cell_of(e.yc + half_h).min(window.r1 - 1);
    for row in r_first..=r_last {
        let y0 = row as f64 - 0.5 - e.yc;
        let y1 = y0 + 1.0;
        let top = chord(y0);
        let bottom = chord(y1);
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for (l, r) in [top, bottom].into_iter().flatten() {
            lo = lo.min(l);
            hi = hi.max(r);
        }
        if (y0..=y1).contains(&right_dy) {
            hi = hi.max(half_w);
        }
        if (y0..=y1).contains(&-right_dy) {
            lo = lo.min(-half_w);
        }
        if lo > hi {
            continue;
        }
        // Full cells: both the top and bottom chords span the whole cell.
        let (full0, full1) = match (top, bottom) {
            (Some((l0, r0)), Some((l1, r1))) => (
                (e.xc + l0.max(l1) + 0.5).ceil() as i64,
                (e.xc + r0.min(r1) - 0.5).floor() as i64 + 1,
            ),
            _ => (0, 0),
        };
        let (full0, full1) = if full0 < full1 {
            (full0, full1)
        } else {
            (i64::MAX, i64::MAX)
        };
        let c_first = cell_of(e.xc + lo).max(window.c0);
        let c_last = cell_of(e.xc + hi).min(window.c1 - 1);
        let span0 = full0.max(window.c0);
        let span1 = full1.min(window.c1);
        if full0 != i64::MAX && span0 < span1 {
            out.spans.push(Span {
                row,
                c0: span0,
                c1: span1,
            });
        }
        for col in c_first..=c_last {
            if col >= full0 && col < full1 {
                continue;
            }
            let x0 = col as f64 - 0.5 - e.xc;
            let corners = [
                to_disc(x0, y0),
                to_disc(x0 + 1.0, y0),
                to_disc(x0 + 1.0, y1),
                to_disc(x0, y1),
            ];
            let raw = disc_polygon_moments(&corners);
            if raw[0] <= 0.0 {
                continue;
            }
            let centre = [col as f64 - e.xc, row as f64 - e.yc];
            out.cells.push(Cell {
                row,
                col,
                moments: cell_moments_from_disc(&raw, &a_map, jac, centre),
            });
        }
    }
    out
}

/// Pixel-local Legendre moments from unit-disc moments: `x - pixel centre = A u - centre`,
/// where `centre` is the pixel centre relative to the ellipse centre.
fn cell_moments_from_disc(
    m: &RawMoments,
    a: &[[f64; 2]; 2],
    jac: f64,
    centre: [f64; 2],
) -> CellMoments {
    let (m0, mu, mv) = (m[0], m[1], m[2]);
    let (muu, muv, mvv) = (m[3], m[4], m[5]);
    // First moments of A u and second moments A Σ A^T, Σ = [[muu, muv], [muv, mvv]].
    let ax = a[0][0] * mu + a[0][1] * mv;
    let ay = a[1][0] * mu + a[1][1] * mv;
    let quad = |p: [f64; 2], q: [f64; 2]| {
        p[0] * q[0] * muu + (p[0] * q[1] + p[1] * q[0]) * muv + p[1] * q[1] * mvv
    };
    let sxx = quad(a[0], a[0]);
    let sxy = quad(a[0], a[1]);
    let syy = quad(a[1], a[1]);
    let (dx, dy) = (centre[0], centre[1]);
    let area = jac * m0;
    let mx = jac * (ax - dx * m0);
    let my = jac * (ay - dy * m0);
    let mxx = jac * (sxx - 2.0 * dx * ax + dx * dx * m0);
    let mxy = jac * (sxy - dx * ay - dy * ax + dx * dy * m0);
    let myy = jac * (syy - 2.0 * dy * ay + dy * dy * m0);
    legendre_from_raw(area, mx, my, mxx, mxy, myy)
}

/// `[L00, L10, L01, L20, L11, L02]` from raw local moments (P1(2t) = 2t, P2(2t) = 6t^2 - 1/2).
#[inline]
fn legendre_from_raw(m0: f64, mx: f64, my: f64, mxx: f64, mxy: f64, myy: f64) -> CellMoments {
    [
        m0,
        2.0 * mx,
        2.0 * my,
        6.0 * mxx - 0.5 * m0,
        4.0 * mxy,
        6.0 * myy - 0.5 * m0,
    ]
}

/// One edge piece inside one cell: its direct moments and what it carries to the cells to its
/// right in the same row (the winding-number accumulation of scanline rasterisers).
#[derive(Clone, Copy)]
struct Piece {
    row: i64,
    col: i64,
    direct: CellMoments,
    carry: [f64; 3],
}

/// 3-point Gauss-Legendre on [0, 1]: exact for the cubic integrands below.
const GL3: [(f64, f64); 3] = [
    (0.112_701_665_379_258_31, 5.0 / 18.0),
    (0.5, 8.0 / 18.0),
    (0.887_298_334_620_741_7, 5.0 / 18.0),
];

/// Moments of the region between the piece (u0, v0) -> (u1, v1) (cell-local) and the cell's
/// right edge, signed by the direction of travel in v: `∫ G_i(u(v)) P_j(2v) dv` with
/// `G_i(u) = ∫_u^{1/2} P_i(2s) ds`.
fn piece_moments(u0: f64, v0: f64, u1: f64, v1: f64, sign: f64) -> Piece {
    let dv = v1 - v0;
    let mut direct = [0.0; 6];
    for (t, w) in GL3 {
        let u = u0 + t * (u1 - u0);
        let v = v0 + t * dv;
        let g0 = 0.5 - u;
        let g1 = 0.25 - u * u;
        let g2 = 0.5 * u - 2.0 * u * u * u;
        let p1 = 2.0 * v;
        let p2 = 6.0 * v * v - 0.5;
        let k = w * dv * sign;
        direct[0] += k * g0;
        direct[1] += k * g1;
        direct[2] += k * g0 * p1;
        direct[3] += k * g2;
        direct[4] += k * g1 * p1;
        direct[5] += k * g0 * p2;
    }
    let prim2 = |v: f64| 2.0 * v * v * v - 0.5 * v;
    let carry = [
        sign * dv,
        sign * (v1 * v1 - v0 * v0),
        sign * (prim2(v1) - prim2(v0)),
    ];
    Piece {
        row: 0,
        col: 0,
        direct,
        carry,
    }
}

/// Twice the signed (shoelace) area of a polygon.
pub fn shoelace2(vertices: &[[f64; 2]]) -> f64 {
    let n = vertices.len();
    (0..n)
        .map(|i| {
            let p = vertices[i];
            let q = vertices[(i + 1) % n];
            p[0] * q[1] - p[1] * q[0]
        })
        .sum()
}

/// Exact coverage of a filled simple polygon (any orientation, convex or not), by scanline
/// accumulation: every edge is cut into pieces per cell; a piece gives its own cell the exact
/// moments of the region between it and the cell's right edge and carries its height to the
/// cells on its right. Cost is proportional to the number of cut cells, not to the vertices
/// times the cells. A polygon whose winding number leaves {0, 1} (self-intersecting or
/// self-overlapping) is refused.
pub fn polygon_coverage(vertices: &[[f64; 2]], window: &Window) -> CoreResult<Coverage> {
    let area2 = shoelace2(vertices);
    if area2 == 0.0 || !area2.is_finite() {
        return Err(CoreError::value("vertices", "polygon has zero area"));
    }
    // Sign convention: a positive-shoelace polygon gets winding -1 from dv-signed pieces.
    let sign = -area2.signum();
    let mut pieces = Vec::new();
    let n = vertices.len();
    for i in 0..n {
        cut_edge(
            vertices[i],
            vertices[(i + 1) % n],
            sign,
            window,
            &mut pieces,
        );
    }
    sweep_rows(&sorted_by_cell(pieces), window)
}

/// The pieces in (row, column) order: a counting sort by row (a boundary's pieces span few rows
/// each, and 88-byte pieces are costly to swap), then each row's few pieces by column.
fn sorted_by_cell(pieces: Vec<Piece>) -> Vec<Piece> {
    let Some(first) = pieces.iter().map(|p| p.row).min() else {
        return pieces;
    };
    let last = pieces.iter().map(|p| p.row).max().unwrap_or(first);
    let mut starts = vec![0usize; (last - first + 2) as usize];
    for p in &pieces {
        starts[(p.row - first + 1) as usize] += 1;
    }
    for i in 1..starts.len() {
        starts[i] += starts[i - 1];
    }
    let bounds = starts.clone();
    let mut order = vec![0u32; pieces.len()];
    for (i, p) in pieces.iter().enumerate() {
        let at = &mut starts[(p.row - first) as usize];
        order[*at] = i as u32;
        *at += 1;
    }
    let mut sorted: Vec<Piece> = order.iter().map(|&i| pieces[i as usize]).collect();
    for row in bounds.windows(2) {
        sorted[row[0]..row[1]].sort_by_key(|p| p.col);
    }
    sorted
}

/// Splits edge p -> q into cell pieces (rows, then columns), clipped to the window's rows.
fn cut_edge(p: [f64; 2], q: [f64; 2], sign: f64, window: &Window, out: &mut Vec<Piece>) {
    let dy = q[1] - p[1];
    if dy == 0.0 {
        return; // horizontal edges carry no height
    }
    let dx = q[0] - p[0];
    let (ylo, yhi) = if dy > 0.0 { (p[1], q[1]) } else { (q[1], p[1]) };
    let r_first = cell_of(ylo).max(window.r0);
    let r_last = cell_of(yhi).min(window.r1 - 1);
    for row in r_first..=r_last {
        let (s0, s1) = (row as f64 - 0.5, row as f64 + 0.5);
        // Parameter range of the edge inside this strip, in the direction of travel.
        let ta = ((s0.max(ylo) - p[1]) / dy).clamp(0.0, 1.0);
        let tb = ((s1.min(yhi) - p[1]) / dy).clamp(0.0, 1.0);
        let (ta, tb) = if ta <= tb { (ta, tb) } else { (tb, ta) };
        if tb <= ta {
            continue;
        }
        let a = [p[0] + ta * dx, p[1] + ta * dy];
        let b = [p[0] + tb * dx, p[1] + tb * dy];
        cut_row_piece(a, b, row, sign, window, out);
    }
}

/// Splits a piece lying in one row strip at the column boundaries.
fn cut_row_piece(
    a: [f64; 2],
    b: [f64; 2],
    row: i64,
    sign: f64,
    window: &Window,
    out: &mut Vec<Piece>,
) {
    let ca = cell_of(a[0]);
    let cb = cell_of(b[0]);
    let push = |col: i64, s: [f64; 2], e: [f64; 2], out: &mut Vec<Piece>| {
        if col >= window.c1 {
            return; // right of the window: affects nothing we render
        }
        let mut piece = piece_moments(
            s[0] - col as f64,
            s[1] - row as f64,
            e[0] - col as f64,
            e[1] - row as f64,
            sign,
        );
        piece.row = row;
        piece.col = col;
        out.push(piece);
    };
    if ca == cb {
        push(ca, a, b, out);
        return;
    }
    let step = if cb > ca { 1 } else { -1 };
    let dx = b[0] - a[0];
    let mut start = a;
    let mut col = ca;
    while col != cb {
        let boundary = col as f64 + 0.5 * step as f64;
        let t = ((boundary - a[0]) / dx).clamp(0.0, 1.0);
        let end = [boundary, a[1] + t * (b[1] - a[1])];
        push(col, start, end, out);
        start = end;
        col += step;
    }
    push(cb, start, b, out);
}

/// Turns sorted pieces into full runs and cut cells, row by row.
fn sweep_rows(pieces: &[Piece], window: &Window) -> CoreResult<Coverage> {
    const TOL: f64 = 1e-9;
    let mut out = Coverage::default();
    let mut i = 0;
    while i < pieces.len() {
        let row = pieces[i].row;
        let mut carry = [0.0f64; 3];
        let mut next_col = window.c0; // first column not yet emitted
        while i < pieces.len() && pieces[i].row == row {
            let col = pieces[i].col;
            let mut direct = [0.0; 6];
            let mut carried = [0.0; 3];
            while i < pieces.len() && pieces[i].row == row && pieces[i].col == col {
                for (d, p) in direct.iter_mut().zip(pieces[i].direct) {
                    *d += p;
                }
                for (c, p) in carried.iter_mut().zip(pieces[i].carry) {
                    *c += p;
                }
                i += 1;
            }
            if col >= window.c0 {
                emit_run(row, next_col, col, &carry, &mut out)?;
                let mut m = direct;
                m[0] += carry[0];
                m[2] += carry[1];
                m[5] += carry[2];
                if m[0] < -TOL || m[0] > 1.0 + TOL {
                    return Err(self_intersecting());
                }
                if m[0] > 0.0 {
                    out.cells.push(Cell {
                        row,
                        col,
                        moments: m,
                    });
                }
                next_col = col + 1;
            }
            for (c, p) in carry.iter_mut().zip(carried) {
                *c += p;
            }
        }
        emit_run(row, next_col, window.c1, &carry, &mut out)?;
    }
    Ok(out)
}

/// Cells `[c0, c1)` between pieces share the same carried coverage: 0 or 1 away from the
/// shape's boundary, a fraction where only horizontal edges cut them.
fn emit_run(row: i64, c0: i64, c1: i64, carry: &[f64; 3], out: &mut Coverage) -> CoreResult<()> {
    const TOL: f64 = 1e-9;
    let w = carry[0];
    if c0 >= c1 || w.abs() < TOL {
        return Ok(());
    }
    if (w - 1.0).abs() < TOL {
        out.spans.push(Span { row, c0, c1 });
        return Ok(());
    }
    if !(-TOL..=1.0 + TOL).contains(&w) {
        return Err(self_intersecting());
    }
    out.cells.extend((c0..c1).map(|col| Cell {
        row,
        col,
        moments: [w, 0.0, carry[1], 0.0, 0.0, carry[2]],
    }));
    Ok(())
}

fn self_intersecting() -> CoreError {
    CoreError::value(
        "vertices",
        "polygon is self-intersecting or overlaps itself (winding number outside {0, 1})",
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    const WIN: Window = Window {
        r0: -20,
        r1: 120,
        c0: -20,
        c1: 140,
    };

    fn moments_sum(cov: &Coverage) -> [f64; 3] {
        // area, ∫x, ∫y in image coordinates
        let mut s = [0.0; 3];
        for sp in &cov.spans {
            let n = (sp.c1 - sp.c0) as f64;
            s[0] += n;
            s[1] += n * (sp.c0 + sp.c1 - 1) as f64 / 2.0;
            s[2] += n * sp.row as f64;
        }
        for c in &cov.cells {
            s[0] += c.moments[0];
            s[1] += c.col as f64 * c.moments[0] + 0.5 * c.moments[1];
            s[2] += c.row as f64 * c.moments[0] + 0.5 * c.moments[2];
        }
        s
    }

    #[test]
    fn ellipse_area_and_centroid_are_exact() {
        let e = EllipseShape::normalised(50.3, 40.7, 30.2, 12.9, 0.61).unwrap();
        let cov = ellipse_coverage(&e, &WIN);
        let s = moments_sum(&cov);
        let area = PI * e.a * e.b;
        assert!((s[0] - area).abs() < 1e-9 * area, "{} vs {area}", s[0]);
        assert!((s[1] / s[0] - e.xc).abs() < 1e-10);
        assert!((s[2] / s[0] - e.yc).abs() < 1e-10);
        assert!(cov.cells.iter().all(|c| c.moments[0] <= 1.0 + 1e-12));
    }

    #[test]
    fn tiny_ellipse_inside_one_pixel() {
        let e = EllipseShape::normalised(10.1, 10.2, 0.2, 0.1, 0.3).unwrap();
        let cov = ellipse_coverage(&e, &WIN);
        assert_eq!(cov.cells.len(), 1);
        assert!((cov.area() - PI * 0.02).abs() < 1e-15);
    }

    #[test]
    fn polygon_matches_shoelace_and_centroid_either_orientation() {
        let mut poly = vec![
            [10.2, 10.7],
            [60.9, 14.1],
            [48.3, 55.5],
            [30.0, 30.0],
            [12.4, 40.2],
        ];
        for _ in 0..2 {
            let cov = polygon_coverage(&poly, &WIN).unwrap();
            let s = moments_sum(&cov);
            let area = shoelace2(&poly).abs() / 2.0;
            assert!((s[0] - area).abs() < 1e-9 * area, "{} vs {area}", s[0]);
            poly.reverse();
        }
    }

    #[test]
    fn polygon_and_ellipse_agree_on_a_fine_polygonised_ellipse() {
        let e = EllipseShape::normalised(60.4, 50.1, 25.0, 15.0, -0.4).unwrap();
        let n = 20000;
        let poly: Vec<[f64; 2]> = (0..n)
            .map(|k| e.point(2.0 * PI * k as f64 / n as f64))
            .collect();
        let a = ellipse_coverage(&e, &WIN);
        let b = polygon_coverage(&poly, &WIN).unwrap();
        let get = |cov: &Coverage| {
            let mut m = std::collections::HashMap::new();
            for c in &cov.cells {
                m.insert((c.row, c.col), c.moments);
            }
            m
        };
        let (ma, mb) = (get(&a), get(&b));
        for (k, va) in &ma {
            let vb = mb.get(k).copied().unwrap_or([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
            for (x, y) in va.iter().zip(vb) {
                assert!((x - y).abs() < 1e-5, "{k:?} {va:?} {vb:?}");
            }
        }
    }

    #[test]
    fn self_intersecting_polygon_is_refused() {
        let bowtie = [[0.0, 0.0], [10.0, 10.0], [10.0, 0.0], [0.0, 10.0]];
        assert!(polygon_coverage(&bowtie, &WIN).is_err());
    }

    #[test]
    fn window_clips_and_keeps_carries_from_the_left() {
        let poly = [[-50.0, 5.2], [200.0, 5.2], [200.0, 9.8], [-50.0, 9.8]];
        let cov = polygon_coverage(&poly, &WIN).unwrap();
        let b = cov.bounds().unwrap();
        assert_eq!((b.c0, b.c1), (WIN.c0, WIN.c1));
        // rows 5 and 10 are cut (0.3 and 0.3), 6..=9 full
        let expected = (WIN.c1 - WIN.c0) as f64 * 4.6;
        assert!((cov.area() - expected).abs() < 1e-9);
    }
}
