//! Many plants stepped at once: [`step_many`] is [`Plant::step`] of every plant made portable
//! ([`Plant::with_portable_trig`]), bit for bit, four (AVX) or eight (AVX-512) at a time.
//!
//! The lanes run the scalar code's operations in the scalar code's order (no fused
//! multiply-add, the same [`crate::trig`] functions), and IEEE-754 rounds each `+ - * /` and
//! `floor` the same way in a vector lane as in a scalar register, so the results are identical,
//! not merely close. The instruction set is picked at run time ([`servo_simd::dispatch`]);
//! without AVX2 (or off x86-64) everything takes the scalar path.

use crate::model::{Plant, State};
use servo_simd::{dispatch, Kernel, Simd};

/// `states[i] = plants[i].step(&states[i], voltages[i], dt, substeps)` for every `i`, with the
/// widest SIMD the CPU has. Panics if the slices differ in length.
#[inline]
pub fn step_many(plants: &[Plant], states: &mut [State], voltages: &[f64], dt: f64, substeps: u32) {
    step_many_with(Simd::detect(), plants, states, voltages, dt, substeps)
}

/// [`step_many`] with at most the instruction set `simd` (falls back to what the CPU supports):
/// every choice gives the same bits, so this is for tests and benchmarks.
pub fn step_many_with(simd: Simd, plants: &[Plant], states: &mut [State], voltages: &[f64], dt: f64, substeps: u32) {
    assert!(plants.len() == states.len() && states.len() == voltages.len(), "one plant, state and voltage each");
    dispatch(simd, StepMany { plants, states, voltages, dt, substeps });
}

struct StepMany<'a> {
    plants: &'a [Plant],
    states: &'a mut [State],
    voltages: &'a [f64],
    dt: f64,
    substeps: u32,
}

impl Kernel for StepMany<'_> {
    type Output = ();

    /// The lanes of the instruction set `W` says `dispatch` compiled this for (AVX-512: 16 and 8
    /// plants at a time, then AVX's 8 and 4; AVX2: AVX's), the remainder one by one.
    #[inline(always)]
    fn run<const W: usize>(self) {
        let StepMany { plants, states, voltages, dt, substeps } = self;
        let mut done = 0;
        #[cfg(target_arch = "x86_64")]
        {
            if W == Simd::Avx512.lanes() {
                // SAFETY: `dispatch` runs the `W = 16` kernel only on a CPU with AVX-512F.
                done = unsafe { x86::avx512(plants, states, voltages, dt, substeps) };
            }
            if W >= Simd::Avx2.lanes() {
                // SAFETY: `W >= 8` only on AVX2 or AVX-512F, both of which imply AVX.
                done += unsafe { x86::avx(&plants[done..], &mut states[done..], &voltages[done..], dt, substeps) };
            }
        }
        for ((p, s), &v) in plants[done..].iter().zip(&mut states[done..]).zip(&voltages[done..]) {
            *s = p.with_portable_trig(true).step(s, v, dt, substeps);
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::*;
    use crate::params::Params;
    use crate::trig::{self, COS, NO_REDUCTION, PIO2_1, PIO2_2, PIO2_3, REDUCE_LIMIT, SIN, TWO_OVER_PI};
    use std::arch::x86_64::*;
    use std::mem::offset_of;

    /// The widest lane set below (`Pair<Avx512>`).
    const MAX_LANES: usize = 16;

    /// One vector of `LANES` f64s. Every method is one correctly rounded IEEE operation per
    /// lane (or an exact bit operation), the same as the scalar code's.
    pub(super) trait Lanes: Copy {
        const LANES: usize;
        unsafe fn splat(v: f64) -> Self;
        unsafe fn from_slice(v: &[f64]) -> Self;
        unsafe fn write(self, out: &mut [f64]);
        unsafe fn add(self, o: Self) -> Self;
        unsafe fn sub(self, o: Self) -> Self;
        unsafe fn mul(self, o: Self) -> Self;
        unsafe fn div(self, o: Self) -> Self;
        unsafe fn floor(self) -> Self;
        /// `(if odd { c } else { s } with its sign flipped where neg_s, ..)`: the quadrant step.
        unsafe fn rotate(s: Self, c: Self, q: Self) -> (Self, Self);
        /// Every lane satisfies `|x| <= limit` (false for NaN).
        unsafe fn all_within(self, limit: f64) -> bool;
        /// Lane `i` = `*(base + i * stride)` (`stride` in bytes): one field of consecutive structs.
        #[inline(always)]
        unsafe fn gather(base: *const f64, stride: usize) -> Self {
            unsafe {
                let mut buf = [0.0; MAX_LANES];
                for (i, b) in buf[..Self::LANES].iter_mut().enumerate() {
                    *b = *base.byte_add(i * stride);
                }
                Self::from_slice(&buf)
            }
        }
    }

    #[derive(Clone, Copy)]
    pub(super) struct Avx(__m256d);

    impl Lanes for Avx {
        const LANES: usize = 4;
        #[inline(always)]
        unsafe fn splat(v: f64) -> Self {
            unsafe { Avx(_mm256_set1_pd(v)) }
        }
        #[inline(always)]
        unsafe fn from_slice(v: &[f64]) -> Self {
            unsafe { Avx(_mm256_loadu_pd(v.as_ptr())) }
        }
        #[inline(always)]
        unsafe fn write(self, out: &mut [f64]) {
            unsafe { _mm256_storeu_pd(out.as_mut_ptr(), self.0) }
        }
        #[inline(always)]
        unsafe fn add(self, o: Self) -> Self {
            unsafe { Avx(_mm256_add_pd(self.0, o.0)) }
        }
        #[inline(always)]
        unsafe fn sub(self, o: Self) -> Self {
            unsafe { Avx(_mm256_sub_pd(self.0, o.0)) }
        }
        #[inline(always)]
        unsafe fn mul(self, o: Self) -> Self {
            unsafe { Avx(_mm256_mul_pd(self.0, o.0)) }
        }
        #[inline(always)]
        unsafe fn div(self, o: Self) -> Self {
            unsafe { Avx(_mm256_div_pd(self.0, o.0)) }
        }
        #[inline(always)]
        unsafe fn floor(self) -> Self {
            unsafe { Avx(_mm256_floor_pd(self.0)) }
        }
        #[inline(always)]
        unsafe fn rotate(s: Self, c: Self, q: Self) -> (Self, Self) {
            unsafe {
                let eq = |v: f64| _mm256_cmp_pd::<_CMP_EQ_OQ>(q.0, _mm256_set1_pd(v));
                let odd = _mm256_or_pd(eq(1.0), eq(3.0));
                let neg_s = _mm256_or_pd(eq(2.0), eq(3.0));
                let neg_c = _mm256_or_pd(eq(1.0), eq(2.0));
                let sign = _mm256_set1_pd(-0.0);
                let so = _mm256_blendv_pd(s.0, c.0, odd);
                let co = _mm256_blendv_pd(c.0, s.0, odd);
                (Avx(_mm256_xor_pd(so, _mm256_and_pd(neg_s, sign))), Avx(_mm256_xor_pd(co, _mm256_and_pd(neg_c, sign))))
            }
        }
        #[inline(always)]
        unsafe fn all_within(self, limit: f64) -> bool {
            unsafe {
                let abs = _mm256_andnot_pd(_mm256_set1_pd(-0.0), self.0);
                _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_LE_OQ>(abs, _mm256_set1_pd(limit))) == 0b1111
            }
        }
    }

    #[derive(Clone, Copy)]
    pub(super) struct Avx512(__m512d);

    impl Lanes for Avx512 {
        const LANES: usize = 8;
        #[inline(always)]
        unsafe fn splat(v: f64) -> Self {
            unsafe { Avx512(_mm512_set1_pd(v)) }
        }
        #[inline(always)]
        unsafe fn from_slice(v: &[f64]) -> Self {
            unsafe { Avx512(_mm512_loadu_pd(v.as_ptr())) }
        }
        #[inline(always)]
        unsafe fn write(self, out: &mut [f64]) {
            unsafe { _mm512_storeu_pd(out.as_mut_ptr(), self.0) }
        }
        #[inline(always)]
        unsafe fn add(self, o: Self) -> Self {
            unsafe { Avx512(_mm512_add_pd(self.0, o.0)) }
        }
        #[inline(always)]
        unsafe fn sub(self, o: Self) -> Self {
            unsafe { Avx512(_mm512_sub_pd(self.0, o.0)) }
        }
        #[inline(always)]
        unsafe fn mul(self, o: Self) -> Self {
            unsafe { Avx512(_mm512_mul_pd(self.0, o.0)) }
        }
        #[inline(always)]
        unsafe fn div(self, o: Self) -> Self {
            unsafe { Avx512(_mm512_div_pd(self.0, o.0)) }
        }
        #[inline(always)]
        unsafe fn floor(self) -> Self {
            unsafe { Avx512(_mm512_roundscale_pd::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(self.0)) }
        }
        #[inline(always)]
        unsafe fn rotate(s: Self, c: Self, q: Self) -> (Self, Self) {
            unsafe {
                let eq = |v: f64| _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(q.0, _mm512_set1_pd(v));
                let (q1, q2, q3) = (eq(1.0), eq(2.0), eq(3.0));
                let so = _mm512_mask_blend_pd(q1 | q3, s.0, c.0);
                let co = _mm512_mask_blend_pd(q1 | q3, c.0, s.0);
                let sign = _mm512_set1_epi64(i64::MIN);
                let flip = |v: __m512d, m: __mmask8| {
                    _mm512_castsi512_pd(_mm512_mask_xor_epi64(_mm512_castpd_si512(v), m, _mm512_castpd_si512(v), sign))
                };
                (Avx512(flip(so, q2 | q3)), Avx512(flip(co, q1 | q2)))
            }
        }
        #[inline(always)]
        unsafe fn gather(base: *const f64, stride: usize) -> Self {
            unsafe {
                let s = stride as i64;
                let index = _mm512_set_epi64(7 * s, 6 * s, 5 * s, 4 * s, 3 * s, 2 * s, s, 0);
                Avx512(_mm512_i64gather_pd::<1>(index, base))
            }
        }
        #[inline(always)]
        unsafe fn all_within(self, limit: f64) -> bool {
            unsafe {
                let abs = _mm512_abs_pd(self.0);
                _mm512_cmp_pd_mask::<_CMP_LE_OQ>(abs, _mm512_set1_pd(limit)) == 0xff
            }
        }
    }

    /// Two vectors side by side: the same operations on twice the plants, in two independent
    /// dependency chains. The RK4 stages, the Horner polynomials and the division are chains of
    /// dependent operations, so one vector leaves the core waiting on latencies; two fill it.
    #[derive(Clone, Copy)]
    pub(super) struct Pair<L>(L, L);

    impl<L: Lanes> Lanes for Pair<L> {
        const LANES: usize = 2 * L::LANES;
        #[inline(always)]
        unsafe fn splat(v: f64) -> Self {
            unsafe { Pair(L::splat(v), L::splat(v)) }
        }
        #[inline(always)]
        unsafe fn from_slice(v: &[f64]) -> Self {
            unsafe { Pair(L::from_slice(v), L::from_slice(&v[L::LANES..])) }
        }
        #[inline(always)]
        unsafe fn write(self, out: &mut [f64]) {
            unsafe {
                self.0.write(out);
                self.1.write(&mut out[L::LANES..]);
            }
        }
        #[inline(always)]
        unsafe fn add(self, o: Self) -> Self {
            unsafe { Pair(self.0.add(o.0), self.1.add(o.1)) }
        }
        #[inline(always)]
        unsafe fn sub(self, o: Self) -> Self {
            unsafe { Pair(self.0.sub(o.0), self.1.sub(o.1)) }
        }
        #[inline(always)]
        unsafe fn mul(self, o: Self) -> Self {
            unsafe { Pair(self.0.mul(o.0), self.1.mul(o.1)) }
        }
        #[inline(always)]
        unsafe fn div(self, o: Self) -> Self {
            unsafe { Pair(self.0.div(o.0), self.1.div(o.1)) }
        }
        #[inline(always)]
        unsafe fn floor(self) -> Self {
            unsafe { Pair(self.0.floor(), self.1.floor()) }
        }
        #[inline(always)]
        unsafe fn rotate(s: Self, c: Self, q: Self) -> (Self, Self) {
            unsafe {
                let ((s0, c0), (s1, c1)) = (L::rotate(s.0, c.0, q.0), L::rotate(s.1, c.1, q.1));
                (Pair(s0, s1), Pair(c0, c1))
            }
        }
        #[inline(always)]
        unsafe fn all_within(self, limit: f64) -> bool {
            unsafe { self.0.all_within(limit) && self.1.all_within(limit) }
        }
        #[inline(always)]
        unsafe fn gather(base: *const f64, stride: usize) -> Self {
            unsafe { Pair(L::gather(base, stride), L::gather(base.byte_add(L::LANES * stride), stride)) }
        }
    }

    /// `trig::poly` lane by lane: Estrin's scheme, the same operations in the same order.
    #[inline(always)]
    unsafe fn poly<L: Lanes>(z: L, c: &[f64; 8]) -> L {
        unsafe {
            let z2 = z.mul(z);
            let z4 = z2.mul(z2);
            let pair = |i: usize| L::splat(c[i]).add(L::splat(c[i + 1]).mul(z));
            let (a0, a1, a2, a3) = (pair(0), pair(2), pair(4), pair(6));
            a0.add(a1.mul(z2)).add(a2.add(a3.mul(z2)).mul(z4))
        }
    }

    /// `trig::sin_cos` lane by lane, the same operations (a group with any lane beyond the
    /// reduction limit or not finite goes lane by lane through the scalar function itself).
    #[inline(always)]
    unsafe fn sin_cos<L: Lanes>(x: L) -> (L, L) {
        unsafe {
            if x.all_within(NO_REDUCTION) {
                let z = x.mul(x);
                let s = x.add(x.mul(z).mul(poly(z, &SIN)));
                let c = L::splat(1.0).sub(L::splat(0.5).mul(z)).add(z.mul(z).mul(poly(z, &COS)));
                return (s, c);
            }
            if !x.all_within(REDUCE_LIMIT) {
                let mut xs = [0.0; MAX_LANES];
                x.write(&mut xs);
                let (mut s, mut c) = ([0.0; MAX_LANES], [0.0; MAX_LANES]);
                for i in 0..L::LANES {
                    (s[i], c[i]) = trig::sin_cos(xs[i]);
                }
                return (L::from_slice(&s), L::from_slice(&c));
            }
            let k = x.mul(L::splat(TWO_OVER_PI)).add(L::splat(0.5)).floor();
            let r = x.sub(k.mul(L::splat(PIO2_1))).sub(k.mul(L::splat(PIO2_2))).sub(k.mul(L::splat(PIO2_3)));
            let z = r.mul(r);
            let s = r.add(r.mul(z).mul(poly(z, &SIN)));
            let c = L::splat(1.0).sub(L::splat(0.5).mul(z)).add(z.mul(z).mul(poly(z, &COS)));
            let q = k.sub(L::splat(4.0).mul(k.mul(L::splat(0.25)).floor()));
            L::rotate(s, c, q)
        }
    }

    /// The plant's coefficients, one lane per plant.
    #[derive(Clone, Copy)]
    struct Coefficients<L> {
        alpha: L,
        beta: L,
        mass_total: L,
        ml: L,
        inertia_pivot: L,
        mgl: L,
        pivot_damping: L,
    }

    /// `Plant::derivative`, the same operations in the same order.
    #[inline(always)]
    unsafe fn derivative<L: Lanes>(p: &Coefficients<L>, s: &[L; 4], v: L) -> [L; 4] {
        unsafe {
            let (x_dot, theta, theta_dot) = (s[1], s[2], s[3]);
            let (sin, cos) = sin_cos(theta);
            let f_cart = p.alpha.mul(v).sub(p.beta.mul(x_dot)).add(p.ml.mul(theta_dot).mul(theta_dot).mul(sin));
            let f_pend = p.mgl.mul(sin).sub(p.pivot_damping.mul(theta_dot));
            let mlc = p.ml.mul(cos);
            let det = p.mass_total.mul(p.inertia_pivot).sub(mlc.mul(mlc));
            let inv_det = L::splat(1.0).div(det);
            let x_acc = p.inertia_pivot.mul(f_cart).sub(mlc.mul(f_pend)).mul(inv_det);
            let theta_acc = p.mass_total.mul(f_pend).sub(mlc.mul(f_cart)).mul(inv_det);
            [x_dot, x_acc, theta_dot, theta_acc]
        }
    }

    #[inline(always)]
    unsafe fn axpy<L: Lanes>(y: &[L; 4], a: L, k: &[L; 4]) -> [L; 4] {
        unsafe { [y[0].add(a.mul(k[0])), y[1].add(a.mul(k[1])), y[2].add(a.mul(k[2])), y[3].add(a.mul(k[3]))] }
    }

    /// `Plant::step` for `L::LANES` plants, `Plant::rk4`'s operations in its order.
    #[inline(always)]
    unsafe fn step<L: Lanes>(p: &Coefficients<L>, s: [L; 4], v: L, dt: f64, substeps: u32) -> [L; 4] {
        unsafe {
            let h = dt / substeps as f64;
            let (half_h, h6, two) = (L::splat(0.5 * h), L::splat(h / 6.0), L::splat(2.0));
            let mut y = s;
            for _ in 0..substeps {
                let k1 = derivative(p, &y, v);
                let k2 = derivative(p, &axpy(&y, half_h, &k1), v);
                let k3 = derivative(p, &axpy(&y, half_h, &k2), v);
                let k4 = derivative(p, &axpy(&y, L::splat(h), &k3), v);
                for i in 0..4 {
                    y[i] = y[i].add(h6.mul(k1[i].add(two.mul(k2[i])).add(two.mul(k3[i])).add(k4[i])));
                }
            }
            y
        }
    }

    /// Step the largest multiple of `L::LANES` plants; returns how many.
    #[inline(always)]
    unsafe fn step_groups<L: Lanes>(
        plants: &[Plant],
        states: &mut [State],
        voltages: &[f64],
        dt: f64,
        substeps: u32,
    ) -> usize {
        unsafe {
            let n = L::LANES;
            let groups = plants.len() / n;
            let mut buf = [0.0f64; MAX_LANES];
            for g in 0..groups {
                // `ps`, `ss`, `vs`: exactly `n` each, so every lane's address below is in bounds.
                let (ps, ss, vs) = (&plants[g * n..][..n], &mut states[g * n..][..n], &voltages[g * n..][..n]);
                // One field of `n` consecutive plants (or states) per vector. The pointers derive
                // from the slices, so they may address all `n` elements.
                let (plant, state) = (std::mem::size_of::<Plant>(), std::mem::size_of::<State>());
                let base = ps.as_ptr().cast::<u8>();
                let field = |offset: usize| L::gather(base.add(offset).cast::<f64>(), plant);
                let coef = Coefficients {
                    alpha: field(offset_of!(Plant, alpha)),
                    beta: field(offset_of!(Plant, beta)),
                    mass_total: field(offset_of!(Plant, mass_total)),
                    ml: field(offset_of!(Plant, ml)),
                    inertia_pivot: field(offset_of!(Plant, inertia_pivot)),
                    mgl: field(offset_of!(Plant, mgl)),
                    pivot_damping: field(offset_of!(Plant, params) + offset_of!(Params, pivot_damping)),
                };
                let s: [L; 4] = std::array::from_fn(|j| L::gather(ss.as_ptr().cast::<f64>().add(j), state));
                let v = L::from_slice(vs);
                let out = step(&coef, s, v, dt, substeps);
                for (j, lane) in out.iter().enumerate() {
                    lane.write(&mut buf);
                    for (i, st) in ss.iter_mut().enumerate() {
                        st[j] = buf[i];
                    }
                }
            }
            groups * n
        }
    }

    #[target_feature(enable = "avx")]
    pub(super) unsafe fn avx(
        plants: &[Plant],
        states: &mut [State],
        voltages: &[f64],
        dt: f64,
        substeps: u32,
    ) -> usize {
        unsafe {
            let done = step_groups::<Pair<Avx>>(plants, states, voltages, dt, substeps);
            done + step_groups::<Avx>(&plants[done..], &mut states[done..], &voltages[done..], dt, substeps)
        }
    }

    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn avx512(
        plants: &[Plant],
        states: &mut [State],
        voltages: &[f64],
        dt: f64,
        substeps: u32,
    ) -> usize {
        unsafe {
            let done = step_groups::<Pair<Avx512>>(plants, states, voltages, dt, substeps);
            done + step_groups::<Avx512>(&plants[done..], &mut states[done..], &voltages[done..], dt, substeps)
        }
    }
}
