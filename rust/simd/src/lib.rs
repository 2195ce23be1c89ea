//! # servo-simd
//!
//! How the workspace's batch kernels use vector instructions, in one place:
//!
//! - [`Simd`] names an instruction set and [`Simd::detect`] picks the widest the CPU has;
//! - [`dispatch`] runs a [`Kernel`] compiled once per instruction set (`#[target_feature]`
//!   wrappers around the kernel's `#[inline(always)]` body), so the same source becomes AVX-512,
//!   AVX2 or baseline (SSE2) code;
//! - [`Lanes`] is what a kernel computes in: `f64` itself (one lane) or that instruction set's
//!   vectors, with the arithmetic operators, so a computation written once over `L: Lanes` is
//!   the scalar code and the vector code.
//!
//! Every instruction set computes the same bits when the lanes do the scalar code's operations
//! in its order, which one source over [`Lanes`] guarantees: each operation is one correctly
//! rounded (or exact) IEEE-754 operation per lane, and nothing fuses a multiply and an add.
//!
//! Why explicit vectors and not arrays the compiler vectorises (as `servo-narx`'s batch does):
//! a computation that keeps its state in registers across many steps (RK4 of a plant) ran
//! markedly slower as `[f64; 8]` arrays (`cargo bench -p servo-plant`): the compiler splits them
//! into scalars and only partly puts them back into vectors. Loops over arrays in memory
//! vectorise well.
//!
//! Inside a kernel, write plain loops rather than `std::array::from_fn` (or other closures a
//! library function calls): such a closure can stay a call, compiled without the kernel's
//! instruction set, and every vector operation in it becomes a call too (a surrogate batch step
//! written that way ran 6x slower). [`Lanes::from_fn`] is `#[inline(always)]` and safe to use.
//!
//! ```
//! use servo_simd::{dispatch, Kernel, Lanes, Simd};
//! struct Axpy<'a>(&'a mut [f64], f64);
//! impl Kernel for Axpy<'_> {
//!     type Output = ();
//!     #[inline(always)]
//!     fn run<L: Lanes>(self) {
//!         let mut chunks = self.0.chunks_exact_mut(L::LANES);
//!         for c in &mut chunks {
//!             let v = L::from_fn(|i| c[i]) * L::splat(self.1) + L::splat(1.0);
//!             v.write(c);
//!         }
//!         for v in chunks.into_remainder() {
//!             *v = *v * self.1 + 1.0; // the same operations, one lane
//!         }
//!     }
//! }
//! let mut v = [1.0, 2.0, 3.0];
//! dispatch(Simd::detect(), Axpy(&mut v, 2.0));
//! assert_eq!(v, [3.0, 5.0, 7.0]);
//! ```

/// An instruction set a kernel may be compiled for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Simd {
    /// What the crate is compiled for (SSE2 on x86-64 by default; everything off x86-64).
    Baseline,
    /// 256-bit AVX2 (x86-64).
    Avx2,
    /// 512-bit AVX-512F (x86-64).
    Avx512,
}

impl Simd {
    /// The widest this CPU supports.
    pub fn detect() -> Simd {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f") {
                return Simd::Avx512;
            }
            if std::is_x86_feature_detected!("avx2") {
                return Simd::Avx2;
            }
        }
        Simd::Baseline
    }

    /// `self`, or the widest this CPU supports below it.
    pub fn supported(self) -> Simd {
        match (self, Simd::detect()) {
            (Simd::Avx512, best) => best,
            (Simd::Avx2, Simd::Baseline) => Simd::Baseline,
            (wanted, _) => wanted,
        }
    }
}

/// A computation [`dispatch`] compiles once per instruction set.
///
/// `run` must be `#[inline(always)]` (it is inlined into each `#[target_feature]` wrapper, which
/// is what makes its loops use that instruction set), and so must everything it calls in its
/// hot loops: a function left out of line is compiled for the baseline.
pub trait Kernel {
    type Output;
    /// The work, with `L` the [`Lanes`] of the instruction set it is compiled for: `f64` on the
    /// baseline, 8 lanes on AVX2, 16 on AVX-512F (two vectors each: two independent dependency
    /// chains per operation keep the core busy where one would wait on latencies). A kernel
    /// whose block width is fixed by its data layout may ignore `L` and use plain loops, which
    /// the compiler vectorises for the instruction set all the same.
    fn run<L: Lanes>(self) -> Self::Output;
}

/// Run `kernel` compiled for `simd`, or for the widest instruction set below it the CPU has
/// ([`Simd::supported`]). Every choice computes the same bits (see the crate documentation).
#[inline]
pub fn dispatch<K: Kernel>(simd: Simd, kernel: K) -> K::Output {
    #[cfg(target_arch = "x86_64")]
    match simd.supported() {
        // SAFETY: `supported` checked that the CPU has the instruction set.
        Simd::Avx512 => return unsafe { x86::avx512(kernel) },
        // SAFETY: as above.
        Simd::Avx2 => return unsafe { x86::avx2(kernel) },
        Simd::Baseline => {}
    }
    let _ = simd;
    kernel.run::<f64>()
}

mod lanes;
#[cfg(target_arch = "x86_64")]
mod x86;

pub use lanes::Lanes;

#[cfg(test)]
mod tests {
    use super::*;

    struct Width;
    impl Kernel for Width {
        type Output = usize;
        #[inline(always)]
        fn run<L: Lanes>(self) -> usize {
            L::LANES
        }
    }

    /// Every operation of the instruction set's lanes, against the same on `f64` lane by lane.
    struct EveryOperation<'a>(&'a [f64], &'a [f64]);
    impl Kernel for EveryOperation<'_> {
        type Output = Vec<f64>;
        #[inline(always)]
        fn run<L: Lanes>(self) -> Vec<f64> {
            let mut out = vec![0.0; 10 * L::LANES];
            let ops = |a: L, b: L| {
                let q = (a.abs() * L::splat(4.0)).floor();
                let q = q - L::splat(4.0) * (q * L::splat(0.25)).floor();
                [
                    a + b,
                    a - b,
                    a * b,
                    a / b,
                    -a,
                    a.floor(),
                    a.abs(),
                    L::select(a.eq(0.5), a, b),
                    q.choose([a, b, -a, -b]),
                    q,
                ]
            };
            for (a, b) in self.0.chunks_exact(L::LANES).zip(self.1.chunks_exact(L::LANES)) {
                let (va, vb) = (L::from_fn(|i| a[i]), L::from_fn(|i| b[i]));
                for (k, v) in ops(va, vb).into_iter().enumerate() {
                    v.write(&mut out[k * L::LANES..]);
                }
                let want: Vec<[f64; 10]> = (0..L::LANES).map(|i| ops_f64(a[i], b[i])).collect();
                for (k, row) in out.chunks_exact(L::LANES).enumerate() {
                    for (i, v) in row.iter().enumerate() {
                        assert_eq!(v.to_bits(), want[i][k].to_bits(), "operation {k}, lane {i}: {} {}", a[i], b[i]);
                    }
                }
                assert_eq!(va.all_lt(0.9), a.iter().all(|v| *v < 0.9));
                assert_eq!(va.all_le(0.9), a.iter().all(|v| *v <= 0.9));
            }
            out
        }
    }

    fn ops_f64(a: f64, b: f64) -> [f64; 10] {
        let q = (a.abs() * 4.0).floor();
        let q = q - 4.0 * (q * 0.25).floor();
        let c = [a, b, -a, -b][q as usize];
        [a + b, a - b, a * b, a / b, -a, a.floor(), a.abs(), if a == 0.5 { a } else { b }, c, q]
    }

    #[test]
    fn every_lane_computes_the_scalar_bits() {
        let a: Vec<f64> = (0..64).map(|i| if i % 5 == 0 { 0.5 } else { (i as f64 * 0.37).sin() * 1.2 }).collect();
        let b: Vec<f64> = (0..64).map(|i| 0.1 + (i as f64 * 0.91).cos()).collect();
        let (mut a_small, b2) = (a.clone(), b.clone());
        a_small.iter_mut().for_each(|v| *v *= 0.5);
        for simd in [Simd::Baseline, Simd::Avx2, Simd::Avx512] {
            dispatch(simd, EveryOperation(&a, &b));
            dispatch(simd, EveryOperation(&a_small, &b2));
        }
    }

    #[test]
    fn dispatch_runs_the_supported_lanes() {
        let lanes = |simd| match simd {
            Simd::Baseline => 1,
            Simd::Avx2 => 8,
            Simd::Avx512 => 16,
        };
        for simd in [Simd::Baseline, Simd::Avx2, Simd::Avx512] {
            assert_eq!(dispatch(simd, Width), lanes(simd.supported()), "{simd:?}");
        }
        assert_eq!(Simd::Baseline.supported(), Simd::Baseline);
        assert_eq!(Simd::Avx512.supported(), Simd::detect());
    }
}
