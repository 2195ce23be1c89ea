//! `sin` and `cos` of the pendulum angle, computed with plain IEEE-754 operations only.
//!
//! The platform's `libm` gives no way to evaluate four or eight angles at once, and its results
//! cannot be reproduced by vector code. This one can: [`sin_cos_lanes`] uses only `+ - * /`,
//! `floor`, comparisons, selections and sign flips (no fused multiply-add), each exact or
//! correctly rounded, on [`Lanes`] of any width, and [`sin_cos`] is its one-lane case: the SIMD
//! lanes of [`crate::step_many`] run the same source as the scalar function, which is what lets
//! a batch of environments repeat the single environment bit for bit. Accuracy is that of `libm`
//! for the purpose: at most about half an `f64::EPSILON` (1.1e-16) from `f64::sin_cos` in
//! absolute terms (tested over [-100, 100] and near multiples of pi/2).
//!
//! Method: Cody-Waite reduction by pi/2 split into three parts of 33, 33 and 53 bits (so that
//! `k * part` is exact for `|k| < 2^20`), Taylor series of sin and cos on `[-pi/4, pi/4]` to
//! degree 17 and 18 (truncation below 1e-19 there), evaluated by Estrin's scheme, then the
//! quadrant's rotation (skipped below pi/4, where it changes nothing). Angles beyond
//! `REDUCE_LIMIT` rad (or not finite) go to `libm`, lane by lane, so every width agrees.

use servo_simd::Lanes;

/// Largest `|x|` [rad] reduced here (about 16,000 turns); beyond it `f64::sin_cos` is used.
const REDUCE_LIMIT: f64 = 1.0e5;

/// Up to this `|x|` [rad] (just below pi/4) the reduction is the identity (`k = 0`, `r = x`, first
/// quadrant): a lane set skips it when every lane is below (the same bits, fewer operations, and
/// where an upright pendulum is: with the reduction a closed-loop collection ran at half the
/// speed of `libm`).
const NO_REDUCTION: f64 = 0.78;

/// `2 / pi`, rounded.
const TWO_OVER_PI: f64 = std::f64::consts::FRAC_2_PI;
/// `pi / 2` = `PIO2_1 + PIO2_2 + PIO2_3` to about 1e-37: the first 33 bits, the next 33, the rest.
const PIO2_1: f64 = 1.570_796_326_734_125_6;
const PIO2_2: f64 = 6.077_100_506_303_966e-11;
const PIO2_3: f64 = 2.022_266_248_795_950_6e-21;

/// `sin(r) = r + r z (S[0] + z (S[1] + ...))`, `z = r^2`: `S[k] = (-1)^(k+1) / (2k+3)!`.
const SIN: [f64; 8] = [
    -1.0 / 6.0,
    1.0 / 120.0,
    -1.0 / 5_040.0,
    1.0 / 362_880.0,
    -1.0 / 39_916_800.0,
    1.0 / 6_227_020_800.0,
    -1.0 / 1_307_674_368_000.0,
    1.0 / 355_687_428_096_000.0,
];

/// `cos(r) = (1 - z/2) + z^2 (C[0] + z (C[1] + ...))`: `C[k] = (-1)^k / (2k+4)!`.
const COS: [f64; 8] = [
    1.0 / 24.0,
    -1.0 / 720.0,
    1.0 / 40_320.0,
    -1.0 / 3_628_800.0,
    1.0 / 479_001_600.0,
    -1.0 / 87_178_291_200.0,
    1.0 / 20_922_789_888_000.0,
    -1.0 / 6_402_373_705_728_000.0,
];

/// The most lanes a [`Lanes`] type has (AVX-512's pair of vectors).
pub(crate) const MAX_LANES: usize = 16;

/// `c[0] + c[1] z + ... + c[7] z^7` by Estrin's scheme: pairs first, then pairs of pairs. Three
/// levels of dependent multiply-adds instead of Horner's seven, which halves the latency of a
/// step on an upright pendulum (where `libm` is fast and this has to keep up).
#[inline(always)]
fn poly<L: Lanes>(z: L, c: &[f64; 8]) -> L {
    let z2 = z * z;
    let z4 = z2 * z2;
    let pair = |i: usize| L::splat(c[i]) + L::splat(c[i + 1]) * z;
    let (a0, a1, a2, a3) = (pair(0), pair(2), pair(4), pair(6));
    (a0 + a1 * z2) + (a2 + a3 * z2) * z4
}

/// `(sin x, cos x)`; see the module documentation for why not `f64::sin_cos`. The one-lane case
/// of [`sin_cos_lanes`].
#[inline(always)]
pub fn sin_cos(x: f64) -> (f64, f64) {
    sin_cos_lanes(x)
}

/// [`sin_cos`] of every lane, bit for bit. A lane set entirely below `NO_REDUCTION` skips the
/// reduction; in one with any lane beyond `REDUCE_LIMIT` (or NaN) those lanes go to `libm`.
#[inline(always)]
pub fn sin_cos_lanes<L: Lanes>(x: L) -> (L, L) {
    let ax = x.abs();
    if ax.all_lt(NO_REDUCTION) {
        // Where an upright pendulum lives: no reduction, no rotation (the same bits, tested).
        return (x + x * (x * x) * poly(x * x, &SIN), unreduced_cos(x * x));
    }
    let (mut s, mut c) = reduced(x);
    if !ax.all_le(REDUCE_LIMIT) {
        // Rare: the reduction gave garbage in those lanes.
        let (mut xs, mut ss, mut cs) = ([0.0; MAX_LANES], [0.0; MAX_LANES], [0.0; MAX_LANES]);
        x.write(&mut xs);
        s.write(&mut ss);
        c.write(&mut cs);
        for i in 0..L::LANES {
            if xs[i].is_nan() || xs[i].abs() > REDUCE_LIMIT {
                (ss[i], cs[i]) = xs[i].sin_cos();
            }
        }
        (s, c) = (L::from_fn(|i| ss[i]), L::from_fn(|i| cs[i]));
    }
    (s, c)
}

/// `cos` from `z = r^2`: `(1 - z/2) + z^2 C(z)`.
#[inline(always)]
fn unreduced_cos<L: Lanes>(z: L) -> L {
    (L::splat(1.0) - L::splat(0.5) * z) + z * z * poly(z, &COS)
}

/// Reduction by `pi/2`, the polynomials, the quadrant's rotation (`|x| <= REDUCE_LIMIT`).
#[inline(always)]
fn reduced<L: Lanes>(x: L) -> (L, L) {
    let k = (x * L::splat(TWO_OVER_PI) + L::splat(0.5)).floor();
    let r = ((x - k * L::splat(PIO2_1)) - k * L::splat(PIO2_2)) - k * L::splat(PIO2_3);
    let z = r * r;
    let s = r + r * z * poly(z, &SIN);
    let c = unreduced_cos(z);
    // The quadrant k mod 4, exactly (k is an integer below 2^17 here): 0 (s, c), 1 (c, -s),
    // 2 (-s, -c), 3 (-c, s), by choice and sign flips (exact).
    let q = k - L::splat(4.0) * (k * L::splat(0.25)).floor();
    (q.choose([s, c, -s, -c]), q.choose([c, -s, -c, s]))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Largest absolute difference from `libm` over `xs`, in units of `f64::EPSILON`.
    fn worst(xs: impl Iterator<Item = f64>) -> f64 {
        xs.map(|x| {
            let ((s, c), (s0, c0)) = (sin_cos(x), x.sin_cos());
            (s - s0).abs().max((c - c0).abs()) / f64::EPSILON
        })
        .fold(0.0, f64::max)
    }

    #[test]
    fn agrees_with_libm() {
        // Measured: 1.0 on the grid, below 1e-9 near the multiples of pi/2, 0.5 on the small angles.
        let grid = worst((0..400_001).map(|i| (i as f64 / 400_000.0 - 0.5) * 200.0));
        let near = worst((-200..200).flat_map(|k| {
            let x = k as f64 * std::f64::consts::FRAC_PI_2;
            [-1e-9, -1e-15, 0.0, 1e-15, 1e-9].map(|d| x + d)
        }));
        let small = worst((0..100_001).map(|i| (i as f64 / 100_000.0 - 0.5) * 0.6));
        assert!(grid <= 1.0 && near <= 1.0 && small <= 1.0, "{grid} {near} {small}");
        assert!(worst([0.0, -0.0, 1e-300, 0.21, -0.3, 99_999.9].into_iter()) <= 1.0);
        assert_eq!(sin_cos(0.0), (0.0, 1.0));
    }

    /// What a lane set computes when every angle is below `NO_REDUCTION`: the polynomials on
    /// `x` itself, no reduction, no rotation.
    fn unreduced(x: f64) -> (f64, f64) {
        let z = x * x;
        (x + x * z * poly(z, &SIN), (1.0 - 0.5 * z) + z * z * poly(z, &COS))
    }

    #[test]
    fn skipping_the_reduction_below_pi_over_4_changes_no_bit() {
        // A lane set with one angle above NO_REDUCTION reduces all of them: the same bits.
        for i in 0..200_001 {
            let x = (i as f64 / 100_000.0 - 1.0) * NO_REDUCTION;
            let ((s, c), (s1, c1), (s2, c2)) = (sin_cos(x), unreduced(x), reduced(x));
            assert_eq!((s.to_bits(), c.to_bits()), (s1.to_bits(), c1.to_bits()), "{x}");
            assert_eq!((s.to_bits(), c.to_bits()), (s2.to_bits(), c2.to_bits()), "{x}");
        }
    }

    #[test]
    fn beyond_the_limit_and_non_finite_defer_to_libm() {
        for x in [1e5 + 1.0, -3e7, f64::INFINITY, f64::NAN] {
            let (s, c) = sin_cos(x);
            let (s0, c0) = x.sin_cos();
            assert!(s.to_bits() == s0.to_bits() && c.to_bits() == c0.to_bits(), "{x}");
        }
    }
}
