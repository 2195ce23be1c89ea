//! # servo-simd
//!
//! How the workspace's batch kernels use vector instructions, in one place:
//!
//! - [`Simd`] names an instruction set and [`Simd::detect`] picks the widest the CPU has;
//! - [`dispatch`] runs a [`Kernel`] compiled once per instruction set (`#[target_feature]`
//!   wrappers around the kernel's `#[inline(always)]` body), so the same source becomes AVX-512,
//!   AVX2 or baseline (SSE2) code.
//!
//! Every instruction set computes the same bits when the kernel's lanes do the scalar code's
//! operations in its order: each `+ - * /` is correctly rounded per lane, and Rust never fuses
//! a multiply and an add on its own.
//!
//! ```
//! use servo_simd::{dispatch, Kernel, Simd};
//! struct Axpy<'a>(&'a mut [f64], f64);
//! impl Kernel for Axpy<'_> {
//!     type Output = ();
//!     #[inline(always)]
//!     fn run<const W: usize>(self) {
//!         // Blocks of W lanes: one loop per operation, which the compiler vectorises.
//!         let (blocks, rest) = self.0.as_chunks_mut::<W>();
//!         for b in blocks {
//!             for v in b.iter_mut() {
//!                 *v = *v * self.1 + 1.0;
//!             }
//!         }
//!         rest.iter_mut().for_each(|v| *v = *v * self.1 + 1.0);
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

    /// The `W` [`dispatch`] gives a kernel on this instruction set: the f64s of two of its
    /// vectors (two independent dependency chains per operation keep the core busy where one
    /// would wait on latencies).
    pub const fn lanes(self) -> usize {
        match self {
            Simd::Baseline => 4,
            Simd::Avx2 => 8,
            Simd::Avx512 => 16,
        }
    }
}

/// A computation [`dispatch`] compiles once per instruction set.
///
/// `run` must be `#[inline(always)]` (it is inlined into each `#[target_feature]` wrapper, which
/// is what makes its lane loops vectors of that width), and so must everything it calls in its
/// lane loops: a function left out of line is compiled for the baseline.
pub trait Kernel {
    type Output;
    /// The work, with `W` = [`Simd::lanes`] of the instruction set it is compiled for (a kernel
    /// whose block width is fixed by its data layout may ignore it).
    fn run<const W: usize>(self) -> Self::Output;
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
    kernel.run::<{ Simd::Baseline.lanes() }>()
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{Kernel, Simd};

    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn avx512<K: Kernel>(kernel: K) -> K::Output {
        kernel.run::<{ Simd::Avx512.lanes() }>()
    }

    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn avx2<K: Kernel>(kernel: K) -> K::Output {
        kernel.run::<{ Simd::Avx2.lanes() }>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Width;
    impl Kernel for Width {
        type Output = usize;
        #[inline(always)]
        fn run<const W: usize>(self) -> usize {
            W
        }
    }

    #[test]
    fn dispatch_runs_the_supported_width() {
        for simd in [Simd::Baseline, Simd::Avx2, Simd::Avx512] {
            assert_eq!(dispatch(simd, Width), simd.supported().lanes(), "{simd:?}");
        }
        assert_eq!(Simd::Baseline.supported(), Simd::Baseline);
        assert_eq!(Simd::Avx512.supported(), Simd::detect());
    }
}
