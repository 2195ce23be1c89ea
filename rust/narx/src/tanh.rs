//! `tanh` of the hidden layer, computed with plain IEEE-754 operations only.
//!
//! `libm`'s `tanh` is one call per value: a batch of rollouts cannot evaluate eight of them in
//! one vector instruction, and at 1,024 rollouts the hidden layer's `tanh` is most of a step.
//! [`tanh`] uses only `+ - * /`, comparisons, selects, sign copies and integer operations on the
//! bits (no fused multiply-add, no table, no call), each exact or correctly rounded, so a vector
//! lane computes exactly the bits a scalar register does: the batch kernel auto-vectorises it,
//! and a scalar run with it is the batch's rollout bit for bit. Accuracy, measured: at most
//! 0.79 ulp from the true value over 400,000 random points in [0, 25] (glibc's `tanh`: 2.09),
//! within 1 ulp of the correctly rounded value on 1,000 reference points
//! (`tests::within_one_ulp_of_the_correctly_rounded_value`), within 2 ulp of `f64::tanh` over
//! 7 million (`tests::agrees_with_libm`).
//!
//! [`Tanh`] picks `libm` or this one where both are offered; `libm` stays the default of every
//! scalar path, so training and the published figures do not move.
//!
//! Method, for `a = |x|`:
//! - `a < SMALL` (0.5625): `x + x z P(z)`, `z = x^2`, `P` an 11-coefficient polynomial fitted to
//!   `(tanh x - x) / x^3` by interpolation at Chebyshev nodes (in 60-digit arithmetic, then rounded).
//!   The correction is at most a tenth of `x`, so its rounding errors weigh a tenth.
//! - otherwise `1 - 2 / (e^(2a) + 1)` with the sign of `x`: `e^(2a) = 2^k e^r` by Cody-Waite
//!   reduction (`ln 2` in two parts), `e^r` by its Taylor series to `r^13` on `|r| <= ln 2 / 2`,
//!   kept as a sum of two doubles, and `e^(2a) + 1`, the quotient and `1 - q` carried with their
//!   rounding errors (Fast2Sum) so that only the quotient's rounding (a quarter ulp: `q < 1/2`
//!   here) and the last addition's remain. Above 20 the argument is clamped: `tanh` rounds to 1
//!   from 19.06 on.
//! - `|x| < 2^-27` returns `x` (`tanh x = x - x^3/3` rounds to `x`, and `-0.0` keeps its sign).
//!
//! [`tanh`] evaluates both branches and selects one, so a loop over lanes has no branch;
//! [`tanh_lanes`] evaluates one branch only when every lane of a block is in it.

/// Which `tanh` a hidden layer uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Tanh {
    /// `f64::tanh` (`libm`): the default of every scalar path (training, `simulate`).
    #[default]
    Libm,
    /// [`tanh`]: vectorises; what the batch free run uses by default.
    Portable,
}

/// Below this `|x|`, the polynomial; from it on, the exponential form (`tanh(SMALL) > 1/2`, so
/// the quotient `2 / (e^(2a) + 1)` is below 1/2 and its rounding is at most a quarter ulp).
const SMALL: f64 = 0.5625;

/// Below this `|x|`, `tanh x` rounds to `x`.
const TINY: f64 = 7.450_580_596_923_828e-9; // 2^-27

/// Arguments are clamped here: `1 - tanh(20) < 2^-54`, so the result is 1 already.
const CLAMP: f64 = 20.0;

/// `P(z) ~ (tanh x - x) / x^3`, `z = x^2 <= SMALL^2`: relative error of `x + x z P` from `P` below
/// 0.07 `f64::EPSILON / 2` (measured in 60-digit arithmetic with these rounded coefficients).
const P: [f64; 11] = [
    -0.333_333_333_333_333_3,
    0.133_333_333_333_323_92,
    -0.053_968_253_967_059_4,
    0.021_869_488_476_962_563,
    -0.008_863_234_021_529_514,
    0.003_592_105_532_132_769,
    -0.001_455_623_977_419_267_8,
    0.000_588_753_711_183_480_4,
    -0.000_234_105_569_366_727_97,
    8.426_522_203_958_066e-5,
    -2.002_674_008_531_768_4e-5,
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

/// `c[0] + c[1] z + ... + c[10] z^10` by Estrin's scheme (pairs, then pairs of pairs): fewer
/// dependent steps than Horner's.
#[inline(always)]
fn poly11(z: f64, c: &[f64; 11]) -> f64 {
    let z2 = z * z;
    let z4 = z2 * z2;
    let z8 = z4 * z4;
    let (a0, a1, a2, a3, a4) = (c[0] + c[1] * z, c[2] + c[3] * z, c[4] + c[5] * z, c[6] + c[7] * z, c[8] + c[9] * z);
    let (b0, b1) = (a0 + a1 * z2, a2 + a3 * z2);
    let b2 = a4 + c[10] * z2;
    (b0 + b1 * z4) + b2 * z8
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
    // Both branches, then a select: a loop over lanes stays branch-free.
    let (s, l) = (small(x), large(x));
    if x.abs() < SMALL {
        s
    } else {
        l
    }
}

/// [`tanh`] of every lane, bit for bit, evaluating only the branch every lane is in when they
/// agree (a trained neuron's pre-activation usually stays on one side of `SMALL` across a
/// block: this halves the cost of the hidden layer).
#[inline(always)]
pub fn tanh_lanes<const W: usize>(x: &[f64; W]) -> [f64; W] {
    // Folds without a short cut, so that the test is one vector comparison per vector.
    let all_small = x.iter().fold(true, |all, v| all & (v.abs() < SMALL));
    let none_small = x.iter().fold(true, |none, v| none & (v.abs() >= SMALL || v.is_nan()));
    // Plain loops, not `map`: that may stay a call, compiled without the caller's vector width.
    let mut out = [0.0; W];
    if all_small {
        for l in 0..W {
            out[l] = small(x[l]);
        }
    } else if none_small {
        for l in 0..W {
            out[l] = large(x[l]);
        }
    } else {
        for l in 0..W {
            out[l] = tanh(x[l]);
        }
    }
    out
}

/// The branch for `|x| < SMALL`: odd polynomial, `x` itself below `TINY`.
#[inline(always)]
fn small(x: f64) -> f64 {
    let z = x * x;
    let p = x + x * (z * poly11(z, &P));
    if x.abs() < TINY {
        x
    } else {
        p
    }
}

/// The branch for `|x| >= SMALL` (and NaN): `1 - 2 / (e^(2|x|) + 1)` with the sign of `x`.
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

    fn worst(xs: impl Iterator<Item = f64>) -> (u64, f64) {
        xs.map(|x| (ulps(tanh(x), x.tanh()), x)).fold((0, 0.0), |m, v| if v.0 > m.0 { v } else { m })
    }

    #[test]
    fn agrees_with_libm() {
        // Dense over [-25, 25] (the clamp, both branches and the switch between them), denser
        // over [-3, 3] and across the switch, geometric over the small values, and the 64
        // neighbours of each branch point. Measured: at most 2 ulp from glibc's tanh, which is
        // itself up to 2.1 ulp from the correctly rounded value (this one: 0.8, see below).
        let grid = worst((0..=4_000_000).map(|i| (i as f64 / 2_000_000.0 - 1.0) * 25.0));
        let switch = worst((0..=1_000_000).map(|i| SMALL + (i as f64 / 500_000.0 - 1.0) * 0.05));
        let core = worst((0..=2_000_000).map(|i| (i as f64 / 1_000_000.0 - 1.0) * 3.0));
        let geometric = worst((0..=200_000).flat_map(|i| {
            let v = (2.0f64).powf(-40.0 + 45.0 * i as f64 / 200_000.0);
            [v, -v]
        }));
        let edges = worst([SMALL, TINY, CLAMP, 19.06, 19.07, 0.549_306_144_334_054_9].into_iter().flat_map(|p| {
            (-64i64..=64).flat_map(move |d| {
                let v = f64::from_bits((p.to_bits() as i64 + d) as u64);
                [v, -v]
            })
        }));
        let all = [grid, switch, core, geometric, edges];
        eprintln!("max ulp from f64::tanh, (ulp, at x), grid/switch/core/geometric/edges: {all:?}");
        assert!(all.iter().all(|w| w.0 <= 2), "{all:?}");
    }

    #[test]
    fn within_one_ulp_of_the_correctly_rounded_value() {
        // 1,000 points (most on [-3, 3], where the hidden layer works) with tanh rounded from
        // 50 digits (mpmath). Measured: every result within 1 ulp, 968 exact; the largest error
        // in real terms over 400,000 random points on [0, 25] was 0.79 ulp (glibc's: 2.09).
        let data = include_str!("../tests/data/tanh_reference.txt");
        let (mut n, mut exact, mut worst) = (0, 0, 0);
        for line in data.lines().filter(|l| !l.starts_with('#')) {
            let mut it = line.split_whitespace().map(|h| f64::from_bits(u64::from_str_radix(h, 16).unwrap()));
            let (x, want) = (it.next().unwrap(), it.next().unwrap());
            let d = ulps(tanh(x), want);
            n += 1;
            exact += usize::from(d == 0);
            worst = worst.max(d);
        }
        eprintln!("{n} reference points: {exact} exact, at most {worst} ulp");
        assert!(n == 1000 && worst <= 1, "{worst}");
    }

    #[test]
    fn lanes_are_tanh_bit_for_bit() {
        let blocks: [[f64; 4]; 5] = [
            [0.1, -0.2, 0.5, -1e-10],                // all small
            [0.6, -3.0, 25.0, f64::NAN],             // none small
            [0.3, -0.9, f64::NEG_INFINITY, -0.0],    // mixed
            [SMALL, -SMALL, SMALL.next_down(), 0.0], // at the switch
            [TINY, -TINY, TINY.next_down(), 1e-300], // tiny
        ];
        for x in blocks {
            let t = tanh_lanes(&x);
            for (a, b) in t.iter().zip(x.map(tanh)) {
                assert!(a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()), "{x:?}");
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
        for x in [1e-9, -1e-9, 1e-30, f64::MIN_POSITIVE, 5e-324, -5e-324, TINY / 2.0] {
            assert_eq!(tanh(x).to_bits(), x.to_bits(), "{x}");
        }
        // Odd exactly, and monotone across the branch switch.
        for i in 0..100_000 {
            let x = i as f64 * 1e-4;
            assert_eq!(tanh(-x).to_bits(), (-tanh(x)).to_bits(), "{x}");
        }
        let mut prev = tanh(SMALL - 1e-6);
        for i in 1..20_000 {
            let t = tanh(SMALL - 1e-6 + i as f64 * 1e-10);
            assert!(t >= prev, "not monotone at {}", SMALL - 1e-6 + i as f64 * 1e-10);
            prev = t;
        }
    }
}
