//! `tanh` of the hidden layer, computed with plain IEEE-754 operations only.
//!
//! `libm`'s `tanh` is one call per value: a batch of rollouts cannot evaluate eight of them in
//! one vector instruction, and at 1,024 rollouts the hidden layer's `tanh` is most of a step.
//! [`tanh`] uses only `+ - * /`, comparisons, selects, sign copies and integer operations on the
//! bits (no fused multiply-add, no table, no call), each exact or correctly rounded, so a vector
//! lane computes exactly the bits a scalar register does: the batch kernel auto-vectorises it,
//! and a scalar run with it is the batch's rollout bit for bit.
//!
//! Accuracy, measured against 40-digit values (mpmath): the largest absolute error over the
//! real line is 5.7e-16 (5.1 ulp, near |x| = 3.75, where `tanh` is 0.9989), from the rounding
//! of the rational form's sums (600,000 points of [0, 4.5]; the form itself is within 1.7e-17);
//! from [`RATIONAL_MAX`] on it is within 1 ulp (about 1.1e-16). Relative to `|tanh x|`, within
//! 4 ulp below |x| = 1 and `x` itself below 1e-8. `libm`'s is within about 1 ulp: the two
//! differ by at most 5.6e-16 (tests `agrees_with_libm`, `max_abs_error_against_the_reference`).
//! In a free run that is a few 1e-16 per hidden activation, against the model's own error of
//! about 1e-4 relative.
//!
//! [`Tanh`] picks `libm` or this one where both are offered; `libm` stays the default of every
//! scalar path, so training and the published figures do not move.
//!
//! Method, for `a = |x|`:
//! - `a <= RATIONAL_MAX` (4.5): `x P(z) / Q(z)`, `z = x^2`, `P` and `Q` of degree 6 (`P(0) =
//!   Q(0) = 1`), fitted by weighted least squares at Chebyshev points in 50-digit arithmetic
//!   (the approximation itself is within 1.7e-17 of `tanh`; the rest is rounding). Odd by
//!   construction, exact at 0 (with the sign of zero), `x` itself for tiny `x` (`z` rounds to
//!   nothing against 1). This is the branch a trained network's pre-activations take (the
//!   default surrogate's stayed within +-3.6 over 256 free runs at 5 V): 12 multiply-adds and
//!   one division, against about 40 operations for the exponential.
//! - otherwise `1 - 2 / (e^(2a) + 1)` with the sign of `x`: `e^(2a) = 2^k e^r` by Cody-Waite
//!   reduction (`ln 2` in two parts), `e^r` by its Taylor series to `r^13` on `|r| <= ln 2 / 2`,
//!   kept as a sum of two doubles, and `e^(2a) + 1`, the quotient and `1 - q` carried with their
//!   rounding errors (Fast2Sum) so that only the quotient's rounding and the last addition's
//!   remain (within 1 ulp). Above 20 the argument is clamped: `tanh` rounds to 1 from 19.06 on.
//!
//! [`tanh_in_place`] evaluates the exponential only when a value of the block needs it, then
//! every value both ways and a select, so that a loop over lanes has no branch.

/// Which `tanh` a hidden layer uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Tanh {
    /// `f64::tanh` (`libm`): the default of every scalar path (training, `simulate`).
    #[default]
    Libm,
    /// [`tanh`]: vectorises; what the batch free run uses by default.
    Portable,
}

/// Up to this `|x|`, the rational form; above it, the exponential one.
pub const RATIONAL_MAX: f64 = 4.5;

/// Arguments are clamped here: `1 - tanh(20) < 2^-54`, so the result is 1 already.
const CLAMP: f64 = 20.0;

/// `P(z)`, constant term first (`tanh x ~ x P(x^2) / Q(x^2)` on `|x| <= RATIONAL_MAX`).
const P: [f64; 7] = [
    1.0,
    0.146_354_166_384_944_67,
    0.005_172_835_412_449_768_5,
    6.480_250_701_801_624e-5,
    3.078_482_849_804_922_7e-7,
    4.716_273_981_025_92e-10,
    1.060_619_410_593_874_1e-13,
];

/// `Q(z)`, constant term first.
const Q: [f64; 7] = [
    1.0,
    0.479_687_499_718_278,
    0.031_735_335_318_542_446,
    0.000_653_168_285_682_381_4,
    5.060_841_744_377_556e-6,
    1.420_423_302_361_342_7e-8,
    1.011_747_992_461_037_2e-11,
];

/// `e^r = 1 + r + r^2 E(r)`: `E[j] = 1 / (j + 2)!`, to `r^13` (the next term is below 5e-18 on
/// `|r| <= ln 2 / 2`).
const E: [f64; 12] = [
    1.0 / 2.0,
    1.0 / 6.0,
    1.0 / 24.0,
    1.0 / 120.0,
    1.0 / 720.0,
    1.0 / 5_040.0,
    1.0 / 40_320.0,
    1.0 / 362_880.0,
    1.0 / 3_628_800.0,
    1.0 / 39_916_800.0,
    1.0 / 479_001_600.0,
    1.0 / 6_227_020_800.0,
];

/// `1 / ln 2`, rounded.
const LOG2_E: f64 = std::f64::consts::LOG2_E;
/// `ln 2 = LN2_HI + LN2_LO` to about 1e-26: `LN2_HI` has 31 significant bits, so `k LN2_HI` is
/// exact for the `k <= 58` used here.
const LN2_HI: f64 = 0.693_147_180_369_123_8;
const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
/// `1.5 * 2^52`: `(v + MAGIC) - MAGIC` rounds `v` to the nearest integer (`|v| < 2^51`), and
/// the low bits of `v + MAGIC` are that integer.
const MAGIC: f64 = 6_755_399_441_055_744.0;

/// `c[0] + c[1] z + ... + c[6] z^6` by Horner's rule (more accurate here than Estrin's scheme,
/// and a block's lanes and the two polynomials already give independent chains).
#[inline(always)]
fn horner7(z: f64, c: &[f64; 7]) -> f64 {
    ((((((c[6] * z + c[5]) * z + c[4]) * z + c[3]) * z + c[2]) * z + c[1]) * z) + c[0]
}

/// `c[0] + c[1] r + ... + c[11] r^11` by Estrin's scheme.
#[inline(always)]
fn poly12(r: f64, c: &[f64; 12]) -> f64 {
    let r2 = r * r;
    let r4 = r2 * r2;
    let r8 = r4 * r4;
    let (a0, a1, a2) = (c[0] + c[1] * r, c[2] + c[3] * r, c[4] + c[5] * r);
    let (a3, a4, a5) = (c[6] + c[7] * r, c[8] + c[9] * r, c[10] + c[11] * r);
    let (b0, b1, b2) = (a0 + a1 * r2, a2 + a3 * r2, a4 + a5 * r2);
    (b0 + b1 * r4) + b2 * r8
}

/// `tanh x` from IEEE operations alone; see the module documentation for how and why.
/// Exact at 0 (keeping the sign of zero) and at infinity (`+-1`); NaN gives NaN.
#[inline(always)]
pub fn tanh(x: f64) -> f64 {
    if x.abs() > RATIONAL_MAX {
        large(x)
    } else {
        rational(x)
    }
}

/// [`tanh`] of every value, in place, bit for bit: the rational form alone when every value is
/// in its range (a trained network's pre-activations are), else both forms and a select per
/// value. Over a block's `[value][lane]` arrays (a hidden layer's), so that the loops are
/// vector operations with many independent chains.
#[inline(always)]
pub fn tanh_in_place<const W: usize>(v: &mut [[f64; W]]) {
    // A fold without a short cut, so that the test is one vector comparison per vector. NaN
    // is "in range": the rational form gives NaN too.
    let any_large = v.iter().fold(false, |any, x| x.iter().fold(any, |any, x| any | (x.abs() > RATIONAL_MAX)));
    // Plain loops, not `map`: that may stay a call, compiled without the caller's vector width.
    if any_large {
        for x in v.iter_mut() {
            for l in 0..W {
                let (r, e) = (rational(x[l]), large(x[l]));
                x[l] = if x[l].abs() > RATIONAL_MAX { e } else { r };
            }
        }
    } else {
        for x in v.iter_mut() {
            for l in 0..W {
                x[l] = rational(x[l]);
            }
        }
    }
}

/// The branch for `|x| <= RATIONAL_MAX` (and NaN): `x P(x^2) / Q(x^2)`.
#[inline(always)]
fn rational(x: f64) -> f64 {
    let z = x * x;
    (x * horner7(z, &P)) / horner7(z, &Q)
}

/// The branch for `|x| > RATIONAL_MAX` (valid from 0.55 on: the quotient below is then under
/// 1/2 and its rounding at most a quarter ulp): `1 - 2 / (e^(2|x|) + 1)` with the sign of `x`.
#[inline(always)]
fn large(x: f64) -> f64 {
    let a = x.abs();
    // y = 2a (exact). NaN passes the clamp (the comparison is false).
    let y = 2.0 * if a > CLAMP { CLAMP } else { a };
    let shifted = y * LOG2_E + MAGIC;
    let k = shifted - MAGIC; // round(y / ln 2), 0..=58
    let r = (y - k * LN2_HI) - k * LN2_LO; // the first difference is exact (Sterbenz)
                                           // 2^k from the integer in the low bits of `shifted` (wrapping: a NaN lane's bits are garbage,
                                           // its result NaN all the same).
    let k_int = shifted.to_bits().wrapping_sub(MAGIC.to_bits());
    let scale = f64::from_bits(k_int.wrapping_add(1023) << 52);
    // e^r = p_hi + p_lo, the rounding of 1 + r recovered exactly (Fast2Sum, |1| >= |r|).
    let p_hi = 1.0 + r;
    let p_lo = (r - (p_hi - 1.0)) + r * r * poly12(r, &E);
    // e^y = e_hi + e_lo (exact scalings).
    let (e_hi, e_lo) = (p_hi * scale, p_lo * scale);
    // e^y + 1 = s + s_err (Fast2Sum twice: e_hi >= 1 here, then |s_hi| >= |s_lo|).
    let s_hi = e_hi + 1.0;
    let s_lo = (1.0 - (s_hi - e_hi)) + e_lo;
    let s = s_hi + s_lo;
    let s_err = s_lo - (s - s_hi);
    // 2 / (s + s_err) = q - q s_err / s to first order, and q s_err / s = q^2 s_err / 2.
    let q = 2.0 / s;
    let one_minus_q = 1.0 - q;
    let one_minus_q_err = (1.0 - one_minus_q) - q; // exact (Fast2Sum, |1| >= |q|)
    (one_minus_q + (one_minus_q_err + 0.5 * q * q * s_err)).copysign(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Distance in units in the last place between two finite doubles of the same sign (or
    /// zero), counted on the ordered integer line of their bit patterns.
    fn ulps(a: f64, b: f64) -> u64 {
        let key = |v: f64| {
            let bits = v.to_bits() as i64;
            if bits < 0 {
                i64::MIN - bits
            } else {
                bits
            }
        };
        key(a).abs_diff(key(b))
    }

    /// The largest `|tanh(x) - f64::tanh(x)|` and ulp distance over `xs`, with where.
    fn worst_abs(xs: impl Iterator<Item = f64>) -> (f64, u64, f64) {
        xs.map(|x| ((tanh(x) - x.tanh()).abs(), ulps(tanh(x), x.tanh()), x))
            .fold((0.0, 0, 0.0), |m, v| (m.0.max(v.0), m.1.max(v.1), if v.0 > m.0 { v.2 } else { m.2 }))
    }

    #[test]
    fn agrees_with_libm() {
        // Dense over [-25, 25] (the clamp, both forms and the switch between them), denser over
        // [-4.5, 4.5] and across the switch, geometric over the small values, and the 64
        // neighbours of each branch point. Measured: within 5.6e-16 of glibc's tanh (itself
        // within about 1.1e-16 of the true value), at most 5 ulp; 4 ulp below |x| = 1, 1 ulp
        // beyond the switch.
        let grid = worst_abs((0..=4_000_000).map(|i| (i as f64 / 2_000_000.0 - 1.0) * 25.0));
        let switch = worst_abs((0..=1_000_000).map(|i| RATIONAL_MAX + (i as f64 / 500_000.0 - 1.0) * 0.05));
        let core = worst_abs((0..=2_000_000).map(|i| (i as f64 / 1_000_000.0 - 1.0) * RATIONAL_MAX));
        let below_one = worst_abs((0..=1_000_000).map(|i| i as f64 / 1_000_000.0));
        let beyond = worst_abs((0..=1_000_000).map(|i| RATIONAL_MAX.next_up() + i as f64 * 2e-5));
        let geometric = worst_abs((0..=200_000).flat_map(|i| {
            let v = (2.0f64).powf(-40.0 + 45.0 * i as f64 / 200_000.0);
            [v, -v]
        }));
        let edges = worst_abs([RATIONAL_MAX, CLAMP, 19.06, 19.07, 1e-8].into_iter().flat_map(|p| {
            (-64i64..=64).flat_map(move |d| {
                let v = f64::from_bits((p.to_bits() as i64 + d) as u64);
                [v, -v]
            })
        }));
        let all = [grid, switch, core, geometric, edges];
        eprintln!("largest |tanh - f64::tanh|, ulp, at x: grid/switch/core/geometric/edges {all:?}");
        eprintln!("below 1: {below_one:?}, beyond the switch: {beyond:?}");
        assert!(all.iter().all(|w| w.0 <= 6e-16 && w.1 <= 6), "{all:?}");
        assert!(below_one.1 <= 4 && beyond.1 <= 1, "{below_one:?} {beyond:?}");
    }

    #[test]
    fn max_abs_error_against_the_reference() {
        // 1,000 points (most on [-3, 3], where the hidden layer works) with tanh rounded from
        // 50 digits (mpmath). Measured: 533 exact, at most 3.3e-16 (3 ulp). The bound documented
        // (5.7e-16) was measured against 40-digit values on 600,000 points of [0, 4.5], the
        // rational form reproduced in numpy (the same IEEE operations in the same order).
        let data = include_str!("../tests/data/tanh_reference.txt");
        let (mut n, mut exact, mut worst, mut worst_ulp) = (0, 0, 0.0f64, 0);
        for line in data.lines().filter(|l| !l.starts_with('#')) {
            let mut it = line.split_whitespace().map(|h| f64::from_bits(u64::from_str_radix(h, 16).unwrap()));
            let (x, want) = (it.next().unwrap(), it.next().unwrap());
            let d = ulps(tanh(x), want);
            n += 1;
            exact += usize::from(d == 0);
            worst = worst.max((tanh(x) - want).abs());
            worst_ulp = worst_ulp.max(d);
        }
        eprintln!("{n} reference points: {exact} exact, at most {worst:e} ({worst_ulp} ulp) from the rounded value");
        // The rounded value is within half an ulp (1.1e-16 / 2 at most) of the true one.
        assert!(n == 1000 && worst <= 5.7e-16 && worst_ulp <= 5, "{worst} {worst_ulp}");
    }

    #[test]
    fn lanes_are_tanh_bit_for_bit() {
        let blocks: [[f64; 4]; 5] = [
            [0.1, -0.2, 0.5, -1e-10],                                        // all rational
            [4.6, -5.0, 25.0, f64::INFINITY],                                // all exponential
            [0.3, -0.9, f64::NEG_INFINITY, -0.0],                            // mixed
            [RATIONAL_MAX, -RATIONAL_MAX, RATIONAL_MAX.next_up(), f64::NAN], // at the switch
            [1e-8, -1e-300, 5e-324, 0.0],                                    // tiny
        ];
        // One block at a time, and all together (one value beyond the range in the whole).
        let mut all = blocks.to_vec();
        tanh_in_place(&mut all);
        for (x, t) in blocks.iter().zip(&all) {
            let mut one = [*x];
            tanh_in_place(&mut one);
            for ((a, b), c) in one[0].iter().zip(x.map(tanh)).zip(t) {
                assert!(a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()), "{x:?}");
                assert!(c.to_bits() == b.to_bits() || (c.is_nan() && b.is_nan()), "{x:?}");
            }
        }
    }

    #[test]
    fn edge_cases() {
        assert_eq!(tanh(0.0).to_bits(), 0.0f64.to_bits());
        assert_eq!(tanh(-0.0).to_bits(), (-0.0f64).to_bits());
        assert_eq!(tanh(f64::INFINITY), 1.0);
        assert_eq!(tanh(f64::NEG_INFINITY), -1.0);
        assert_eq!(tanh(f64::MAX), 1.0);
        assert_eq!(tanh(-1e300), -1.0);
        assert_eq!(tanh(20.0), 1.0);
        assert!(tanh(f64::NAN).is_nan());
        assert!(tanh(-f64::NAN).is_nan());
        for x in [1e-9, -1e-9, 1e-30, f64::MIN_POSITIVE, 5e-324, -5e-324, 7.45e-9] {
            assert_eq!(tanh(x).to_bits(), x.to_bits(), "{x}");
        }
        // Odd exactly; never beyond +-1.
        for i in 0..200_000 {
            let x = i as f64 * 1e-4;
            assert_eq!(tanh(-x).to_bits(), (-tanh(x)).to_bits(), "{x}");
            assert!(tanh(x) <= 1.0, "{x}");
        }
        // The step where the forms switch is within their errors (tanh is flat there: 4e-4).
        let (below, above) = (tanh(RATIONAL_MAX), tanh(RATIONAL_MAX.next_up()));
        assert!((above - below).abs() <= 6e-16, "{below} {above}");
    }
}
