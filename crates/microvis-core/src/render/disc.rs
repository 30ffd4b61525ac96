//! Exact moments of the unit disc intersected with a convex polygon.
//!
//! The region is split into one signed piece per polygon edge: the "triangle" between the
//! disc centre and the edge (Green's theorem with the origin as the reference point). Where the
//! edge runs outside the disc the piece is a circular sector instead of a triangle. Each piece
//! has closed-form moments, so the sum is exact up to rounding, whatever the polygon's size.

/// Raw moments `[∫1, ∫u, ∫v, ∫u², ∫uv, ∫v²]` over a region of the plane.
pub type RawMoments = [f64; 6];

/// Moments of `unit disc ∩ polygon`; `polygon` must be convex with positive shoelace area.
pub fn disc_polygon_moments(polygon: &[[f64; 2]]) -> RawMoments {
    let mut m = [0.0; 6];
    for (i, &p) in polygon.iter().enumerate() {
        let q = polygon[(i + 1) % polygon.len()];
        edge_piece(p, q, &mut m);
    }
    m
}

/// Adds the signed piece of `disc ∩ triangle(origin, p, q)`.
fn edge_piece(p: [f64; 2], q: [f64; 2], m: &mut RawMoments) {
    let d = [q[0] - p[0], q[1] - p[1]];
    let a = d[0] * d[0] + d[1] * d[1];
    if a == 0.0 {
        return;
    }
    // |p + t d|^2 = 1  <=>  a t^2 + 2 b t + c = 0
    let b = p[0] * d[0] + p[1] * d[1];
    let c = p[0] * p[0] + p[1] * p[1] - 1.0;
    let disc = b * b - a * c;
    if disc <= 0.0 {
        sector(p, q, m);
        return;
    }
    let s = disc.sqrt();
    let lo = ((-b - s) / a).clamp(0.0, 1.0);
    let hi = ((-b + s) / a).clamp(0.0, 1.0);
    if lo >= hi {
        sector(p, q, m);
        return;
    }
    let e0 = [p[0] + lo * d[0], p[1] + lo * d[1]];
    let e1 = [p[0] + hi * d[0], p[1] + hi * d[1]];
    if lo > 0.0 {
        sector(p, e0, m);
    }
    triangle(e0, e1, m);
    if hi < 1.0 {
        sector(e1, q, m);
    }
}

/// Triangle (origin, a, b), signed by the orientation.
fn triangle(a: [f64; 2], b: [f64; 2], m: &mut RawMoments) {
    let s = 0.5 * (a[0] * b[1] - a[1] * b[0]);
    m[0] += s;
    m[1] += s * (a[0] + b[0]) / 3.0;
    m[2] += s * (a[1] + b[1]) / 3.0;
    m[3] += s * (a[0] * a[0] + a[0] * b[0] + b[0] * b[0]) / 6.0;
    m[4] += s * (2.0 * a[0] * a[1] + a[0] * b[1] + b[0] * a[1] + 2.0 * b[0] * b[1]) / 12.0;
    m[5] += s * (a[1] * a[1] + a[1] * b[1] + b[1] * b[1]) / 6.0;
}

/// Unit-disc sector from the direction of `a` to the direction of `b` (signed angle < pi).
fn sector(a: [f64; 2], b: [f64; 2], m: &mut RawMoments) {
    let na = a[0].hypot(a[1]);
    let nb = b[0].hypot(b[1]);
    if na == 0.0 || nb == 0.0 {
        return;
    }
    let (ax, ay) = (a[0] / na, a[1] / na);
    let (bx, by) = (b[0] / nb, b[1] / nb);
    let angle = (ax * by - ay * bx).atan2(ax * bx + ay * by);
    // In polar coordinates: ∫∫ f r dr dphi over r in [0, 1]; sin(2 phi) = 2 sin cos.
    let sin2 = 2.0 * (bx * by - ax * ay);
    m[0] += 0.5 * angle;
    m[1] += (by - ay) / 3.0;
    m[2] += (ax - bx) / 3.0;
    m[3] += (0.5 * angle + 0.25 * sin2) / 4.0;
    m[4] += (by * by - ay * ay) / 8.0;
    m[5] += (0.5 * angle - 0.25 * sin2) / 4.0;
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn square(x0: f64, y0: f64, x1: f64, y1: f64) -> Vec<[f64; 2]> {
        vec![[x0, y0], [x1, y0], [x1, y1], [x0, y1]]
    }

    #[test]
    fn disc_inside_a_large_square_gives_the_disc_moments() {
        let m = disc_polygon_moments(&square(-3.0, -2.0, 4.0, 5.0));
        let want = [PI, 0.0, 0.0, PI / 4.0, 0.0, PI / 4.0];
        for (got, want) in m.iter().zip(want) {
            assert!((got - want).abs() < 1e-14, "{m:?}");
        }
    }

    #[test]
    fn square_inside_the_disc_gives_the_square_moments() {
        let m = disc_polygon_moments(&square(-0.3, -0.2, 0.5, 0.4));
        let area = 0.8 * 0.6;
        assert!((m[0] - area).abs() < 1e-15);
        assert!((m[1] - area * 0.1).abs() < 1e-15);
        assert!((m[2] - area * 0.1).abs() < 1e-15);
        let mxx = 0.6 * (0.5f64.powi(3) + 0.3f64.powi(3)) / 3.0;
        assert!((m[3] - mxx).abs() < 1e-15);
    }

    #[test]
    fn half_plane_gives_the_half_disc() {
        let m = disc_polygon_moments(&square(0.0, -2.0, 2.0, 2.0));
        assert!((m[0] - PI / 2.0).abs() < 1e-14);
        assert!((m[1] - 2.0 / 3.0).abs() < 1e-14);
        assert!(m[2].abs() < 1e-14);
        assert!((m[3] - PI / 8.0).abs() < 1e-14);
    }

    #[test]
    fn circular_segment_matches_the_formula() {
        // x >= 0.5: segment of half-angle 60 degrees, area = (2t - sin 2t)/2.
        let m = disc_polygon_moments(&square(0.5, -2.0, 2.0, 2.0));
        let t = PI / 3.0;
        assert!((m[0] - (2.0 * t - (2.0 * t).sin()) / 2.0).abs() < 1e-14);
        // centroid of a segment: 4 sin^3 t / (3 (2t - sin 2t))
        let xc = 4.0 * t.sin().powi(3) / (3.0 * (2.0 * t - (2.0 * t).sin()));
        assert!((m[1] / m[0] - xc).abs() < 1e-13);
    }

    #[test]
    fn disjoint_polygon_has_no_moments() {
        let m = disc_polygon_moments(&square(1.5, 1.5, 2.0, 2.0));
        assert!(m.iter().all(|v| v.abs() < 1e-15), "{m:?}");
    }
}
