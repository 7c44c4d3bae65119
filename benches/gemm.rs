//! `gemm_nt` against the `gemm` crate (what it wrapped before), side by side, for the model's
//! shapes at paper size (D = F = 512): large batch (1000 candidates × 9 tokens) and batch 1.
//!
//! First a summary: both implementations interleaved in rounds, best time of each (the machine
//! is shared, so the minimum is the least disturbed run), GFLOP/s and their ratio. Then the
//! criterion groups (skip them with `GEMM_BENCH_SUMMARY_ONLY=1`; `GEMM_BENCH_FILTER=m9_` keeps
//! the summary's shapes whose name contains that). Threads: rayon's global pool,
//! `RAYON_NUM_THREADS=1` for one.

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{BenchmarkId, Criterion, Throughput};
use vertiformer::bench_support::{Mat, gelu, gemm_nt};
use vertiformer::model::ops::Epilogue;

/// (M, K, N, epilogue).
const SHAPES: &[(usize, usize, usize, Epilogue)] = &[
    (9000, 512, 512, Epilogue::Store),
    (9000, 512, 1024, Epilogue::Store),
    (9000, 512, 1536, Epilogue::Store),
    (9000, 512, 512, Epilogue::Gelu),
    (9000, 512, 512, Epilogue::Accumulate),
    (6000, 512, 1536, Epilogue::Store),
    (3000, 512, 512, Epilogue::Store),
    (3000, 512, 1024, Epilogue::Store),
    (3000, 512, 1536, Epilogue::Store),
    (9000, 512, 6, Epilogue::Store),
    (9000, 2, 128, Epilogue::Store),
    (300, 512, 512, Epilogue::Store),
    (96, 512, 1536, Epilogue::Store),
    (64, 512, 512, Epilogue::Store),
    (48, 512, 1536, Epilogue::Store),
    (32, 512, 512, Epilogue::Store),
    (24, 512, 1536, Epilogue::Store),
    (18, 512, 1536, Epilogue::Store),
    (9, 512, 512, Epilogue::Store),
    (9, 512, 1024, Epilogue::Store),
    (9, 512, 1536, Epilogue::Store),
    (9, 512, 512, Epilogue::Gelu),
    (6, 512, 1536, Epilogue::Store),
    (3, 512, 512, Epilogue::Store),
    (3, 512, 1536, Epilogue::Store),
    (9, 256, 256, Epilogue::Store),
    (3, 256, 256, Epilogue::Store),
];

/// Operands of one shape.
struct Case {
    m: usize,
    k: usize,
    n: usize,
    epi: Epilogue,
    x: Vec<f32>,
    w: Vec<f32>,
    b: Vec<f32>,
    y: Vec<f32>,
}

impl Case {
    fn new(&(m, k, n, epi): &(usize, usize, usize, Epilogue)) -> Self {
        let v = |len: usize, s: usize| -> Vec<f32> {
            (0..len)
                .map(|i| ((i * 7919 + s * 104729) % 1999) as f32 / 1999.0 - 0.5)
                .collect()
        };
        Case {
            m,
            k,
            n,
            epi,
            x: v(m * k, 1),
            w: v(n * k, 2),
            b: v(n, 3),
            y: vec![0.0; m * n],
        }
    }

    fn name(&self) -> String {
        let e = match self.epi {
            Epilogue::Store => "",
            Epilogue::Gelu => "_gelu",
            Epilogue::Accumulate => "_acc",
        };
        format!("m{}_k{}_n{}{e}", self.m, self.k, self.n)
    }

    fn flops(&self) -> u64 {
        2 * (self.m * self.n * self.k) as u64
    }

    fn ours(&mut self) {
        let x = Mat {
            data: &self.x,
            rows: self.m,
            stride: self.k,
        };
        gemm_nt(
            x,
            self.k,
            &self.w,
            self.n,
            Some(&self.b),
            &mut self.y,
            self.n,
            self.epi,
        );
        black_box(&mut self.y);
    }

    /// What `gemm_nt` did before: bias rows copied into `y`, the `gemm` crate, a GELU pass.
    fn gemm_crate(&mut self) {
        let (m, n, k) = (self.m, self.n, self.k);
        if self.epi == Epilogue::Accumulate {
            for row in self.y.chunks_mut(n) {
                row.iter_mut().zip(&self.b).for_each(|(v, b)| *v += b);
            }
        } else {
            for row in self.y.chunks_mut(n) {
                row.copy_from_slice(&self.b);
            }
        }
        let threads = rayon::current_num_threads();
        let par = if m * n * k >= 1 << 18 && threads > 1 {
            gemm::Parallelism::Rayon(threads)
        } else {
            gemm::Parallelism::None
        };
        // SAFETY: x is m×k, w is n×k, y is m×n, all contiguous, as the strides say.
        unsafe {
            gemm::gemm(
                m,
                n,
                k,
                self.y.as_mut_ptr(),
                1,
                n as isize,
                true,
                self.x.as_ptr(),
                1,
                k as isize,
                self.w.as_ptr(),
                k as isize,
                1,
                1.0f32,
                1.0f32,
                false,
                false,
                false,
                par,
            );
        }
        if self.epi == Epilogue::Gelu {
            self.y.iter_mut().for_each(|v| *v = gelu(*v));
        }
        black_box(&mut self.y);
    }
}

/// Best time per call of `f` over `rounds` rounds of `reps` calls.
fn best(f: &mut impl FnMut(), reps: usize) -> f64 {
    let t = Instant::now();
    for _ in 0..reps {
        f();
    }
    t.elapsed().as_secs_f64() / reps as f64
}

fn summary() {
    println!(
        "threads {}; best of interleaved rounds (GFLOP/s)",
        rayon::current_num_threads()
    );
    println!(
        "{:<22} {:>10} {:>10} {:>7} {:>10}",
        "shape", "ours", "gemm", "ratio", "ours µs"
    );
    let filter = std::env::var("GEMM_BENCH_FILTER").unwrap_or_default();
    for s in SHAPES {
        let mut c = Case::new(s);
        if !c.name().contains(&filter) {
            continue;
        }
        // Calls per round: about 20 ms of work at 100 GFLOP/s.
        let reps = (2e9 / c.flops() as f64).clamp(1.0, 2000.0) as usize;
        c.ours();
        c.gemm_crate();
        let (mut ours, mut theirs) = (f64::MAX, f64::MAX);
        for _ in 0..7 {
            ours = ours.min(best(&mut || c.ours(), reps));
            theirs = theirs.min(best(&mut || c.gemm_crate(), reps));
        }
        let g = |t: f64| c.flops() as f64 / t / 1e9;
        println!(
            "{:<22} {:>10.1} {:>10.1} {:>7.2} {:>10.1}",
            c.name(),
            g(ours),
            g(theirs),
            theirs / ours,
            ours * 1e6
        );
    }
}

fn criterion_groups(cr: &mut Criterion) {
    for s in SHAPES {
        let mut c = Case::new(s);
        let mut g = cr.benchmark_group(format!("gemm/{}", c.name()));
        g.throughput(Throughput::Elements(c.flops()));
        g.warm_up_time(Duration::from_millis(500));
        g.measurement_time(Duration::from_secs(2));
        g.sample_size(20);
        g.bench_function(BenchmarkId::from_parameter("vertiformer"), |b| {
            b.iter(|| c.ours())
        });
        g.bench_function(BenchmarkId::from_parameter("gemm_crate"), |b| {
            b.iter(|| c.gemm_crate())
        });
        g.finish();
    }
}

fn main() {
    summary();
    if std::env::var_os("GEMM_BENCH_SUMMARY_ONLY").is_none() {
        let mut cr = Criterion::default().configure_from_args();
        criterion_groups(&mut cr);
        cr.final_summary();
    }
}
