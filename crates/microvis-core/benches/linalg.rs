//! Which SVD backend for which size: the fixed 16 x 6 path, nalgebra `DMatrix` and faer.
//! Run: cargo bench -p microvis-core --bench linalg

use divan::Bencher;
use microvis_core::linalg::{self, Svd};
use nalgebra::DMatrix;

fn main() {
    divan::main();
}

const SHAPES: [(usize, usize); 4] = [(16, 6), (24, 12), (32, 32), (64, 64)];

fn matrix(rows: usize, cols: usize) -> DMatrix<f64> {
    // deterministic, well-conditioned enough entries
    DMatrix::from_fn(rows, cols, |i, j| {
        ((i * 31 + j * 17) % 23) as f64 / 23.0 - 0.5 + (i == j) as u8 as f64
    })
}

#[divan::bench(args = SHAPES)]
fn microvis_pinv_cond(bencher: Bencher, (rows, cols): (usize, usize)) {
    let a = matrix(rows, cols);
    let mut out = vec![0.0; rows * cols];
    bencher.bench_local(|| {
        let svd = Svd::new("a", divan::black_box(&a).into(), true).unwrap();
        svd.pinv_into(None, &mut out).unwrap();
        svd.cond()
    });
}

#[divan::bench(args = SHAPES)]
fn nalgebra_dmatrix_svd(bencher: Bencher, (rows, cols): (usize, usize)) {
    let a = matrix(rows, cols);
    bencher.bench_local(|| {
        nalgebra::SVD::new(divan::black_box(&a).clone(), true, true).singular_values[0]
    });
}

#[divan::bench(args = SHAPES)]
fn faer_thin_svd(bencher: Bencher, (rows, cols): (usize, usize)) {
    let source = matrix(rows, cols);
    let a = faer::Mat::<f64>::from_fn(rows, cols, |i, j| source[(i, j)]);
    bencher.bench_local(|| divan::black_box(&a).thin_svd().unwrap().S()[0]);
}

#[divan::bench]
fn microvis_cond_16x6(bencher: Bencher) {
    let a = matrix(16, 6);
    bencher.bench_local(|| linalg::cond("a", divan::black_box(&a).into()).unwrap());
}
