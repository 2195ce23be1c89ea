//! The one start-state generator of every env: [`draw_start`], uniform in the starting box from
//! NumPy's default generator, bit for bit `numpy.random.Generator(PCG64(SeedSequence(seed)))`,
//! which is what Gymnasium's `seeding.np_random(seed)` builds for every `Env.np_random`.
//!
//! The single envs draw from their `np_random`'s PCG64 stream (its next raw outputs, handed to
//! Rust as a [`Replay`]; [`Pcg64::from_parts`] takes its state where a caller has it), the batch
//! from one such stream per sub-env: so sub-env `i` of a batch reset with `seed` repeats a
//! single env reset with `seed + i`, autoresets included, without any Python in the loop.
//!
//! Written from the published algorithms: O'Neill's PCG family (128-bit LCG, XSL-RR output; NumPy
//! advances the state before the output), NumPy's `SeedSequence` entropy mixing (NEP 19, the
//! `hashmix`/`mix` construction with its documented constants) and its `next_double`
//! (`(next_u64 >> 11) * 2^-53`). Checked against NumPy in the tests here and in `tests/test_vector.py`.

use crate::START_HALF_WIDTH;
use servo_plant::State;

const INIT_A: u32 = 0x43b0_d7e5;
const MULT_A: u32 = 0x931e_8875;
const INIT_B: u32 = 0x8b51_f9dd;
const MULT_B: u32 = 0x58f3_8ded;
const MIX_MULT_L: u32 = 0xca01_f9dd;
const MIX_MULT_R: u32 = 0x4973_f715;
const XSHIFT: u32 = 16;
const POOL_SIZE: usize = 4;

/// The 128-bit multiplier of NumPy's PCG64 (PCG's default for 128-bit state).
const PCG_MULT: u128 = 0x2360_ed05_1fc6_5da4_4385_df64_9fcc_f645;

/// `SeedSequence(seed).generate_state(n_words, np.uint32)` for an integer `seed`.
fn seed_sequence_words(seed: u64, out: &mut [u32]) {
    // The seed as little-endian 32-bit words, as SeedSequence coerces an int (0 is one word).
    let entropy: Vec<u32> = if seed >> 32 == 0 { vec![seed as u32] } else { vec![seed as u32, (seed >> 32) as u32] };
    let mut hash_const = INIT_A;
    let mut hashmix = |value: u32| {
        let mut v = value ^ hash_const;
        hash_const = hash_const.wrapping_mul(MULT_A);
        v = v.wrapping_mul(hash_const);
        v ^ (v >> XSHIFT)
    };
    let mix = |x: u32, y: u32| {
        let r = MIX_MULT_L.wrapping_mul(x).wrapping_sub(MIX_MULT_R.wrapping_mul(y));
        r ^ (r >> XSHIFT)
    };
    let mut pool = [0u32; POOL_SIZE];
    for (i, slot) in pool.iter_mut().enumerate() {
        *slot = hashmix(entropy.get(i).copied().unwrap_or(0));
    }
    for src in 0..POOL_SIZE {
        for dst in 0..POOL_SIZE {
            if src != dst {
                let h = hashmix(pool[src]);
                pool[dst] = mix(pool[dst], h);
            }
        }
    }
    // (Entropy longer than the pool would be mixed in here; a u64 is at most two words.)
    let mut hash_const = INIT_B;
    for (i, word) in out.iter_mut().enumerate() {
        let mut v = pool[i % POOL_SIZE] ^ hash_const;
        hash_const = hash_const.wrapping_mul(MULT_B);
        v = v.wrapping_mul(hash_const);
        *word = v ^ (v >> XSHIFT);
    }
}

/// NumPy's `PCG64` bit generator (the XSL-RR variant, NumPy's default).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pcg64 {
    state: u128,
    inc: u128,
}

impl Pcg64 {
    /// The generator `numpy.random.PCG64(numpy.random.SeedSequence(seed))` starts as.
    pub fn from_seed(seed: u64) -> Self {
        let mut w = [0u32; 8];
        seed_sequence_words(seed, &mut w);
        let u64s: [u64; 4] = std::array::from_fn(|i| w[2 * i] as u64 | ((w[2 * i + 1] as u64) << 32));
        let init_state = ((u64s[0] as u128) << 64) | u64s[1] as u128;
        let init_seq = ((u64s[2] as u128) << 64) | u64s[3] as u128;
        let mut rng = Pcg64 { state: 0, inc: (init_seq << 1) | 1 };
        rng.advance();
        rng.state = rng.state.wrapping_add(init_state);
        rng.advance();
        rng
    }

    /// Rebuild from [`Pcg64::to_parts`] (for snapshots). `inc` must be odd.
    pub fn from_parts(state: u128, inc: u128) -> Option<Self> {
        (inc & 1 == 1).then_some(Pcg64 { state, inc })
    }

    /// `(state, increment)`: everything the generator is.
    pub fn to_parts(&self) -> (u128, u128) {
        (self.state, self.inc)
    }

    #[inline]
    fn advance(&mut self) {
        self.state = self.state.wrapping_mul(PCG_MULT).wrapping_add(self.inc);
    }

    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.advance();
        let x = ((self.state >> 64) as u64) ^ (self.state as u64);
        x.rotate_right((self.state >> 122) as u32)
    }

    /// A double in `[0, 1)`, as `Generator.random()`.
    #[inline]
    pub fn next_f64(&mut self) -> f64 {
        RandomBits::next_f64(self)
    }

    /// `Generator.uniform(low, high)`: `low + (high - low) * next_f64()`.
    #[inline]
    pub fn uniform(&mut self, low: f64, high: f64) -> f64 {
        RandomBits::uniform(self, low, high)
    }
}

/// Where a start's random numbers come from: 64-bit outputs, turned into doubles as NumPy's
/// `Generator` turns its bit generator's (`next_double`, `uniform`).
pub trait RandomBits {
    fn next_u64(&mut self) -> u64;

    /// A double in `[0, 1)`, as `Generator.random()`: `(next_u64 >> 11) * 2^-53`.
    #[inline]
    fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0)
    }

    /// `Generator.uniform(low, high)`: `low + (high - low) * next_f64()`.
    #[inline]
    fn uniform(&mut self, low: f64, high: f64) -> f64 {
        low + (high - low) * self.next_f64()
    }
}

impl RandomBits for Pcg64 {
    #[inline]
    fn next_u64(&mut self) -> u64 {
        Pcg64::next_u64(self)
    }
}

/// Outputs a bit generator has already produced, handed over in order: what a single env's
/// `np_random.bit_generator.random_raw(n)` returns. Reading them is drawing from that generator
/// (its state moved on by exactly these `n` outputs), without copying its state to Rust and back.
#[derive(Debug, Clone)]
pub struct Replay<'a> {
    raw: std::slice::Iter<'a, u64>,
}

impl<'a> Replay<'a> {
    pub fn new(raw: &'a [u64]) -> Self {
        Replay { raw: raw.iter() }
    }

    /// Outputs not read yet.
    pub fn remaining(&self) -> usize {
        self.raw.len()
    }
}

impl RandomBits for Replay<'_> {
    /// # Panics
    /// When every output has been read: callers hand over as many as they draw
    /// (`EnvCore::start_draws`), which the binding checks first.
    #[inline]
    fn next_u64(&mut self) -> u64 {
        *self.raw.next().expect("a Replay holds as many outputs as are drawn from it")
    }
}

/// 64-bit outputs [`draw_start`] reads: one per state.
pub const START_DRAWS: usize = 4;

/// A random start: each state uniform in `[-START_HALF_WIDTH, START_HALF_WIDTH]` [m, m/s, rad,
/// rad/s], drawn in the order x, x_dot, theta, theta_dot, as NumPy fills
/// `np_random.uniform(-0.05, 0.05, size=4)`.
#[inline]
pub fn draw_start(rng: &mut impl RandomBits) -> State {
    // `from_fn` calls in index order.
    std::array::from_fn(|_| rng.uniform(-START_HALF_WIDTH, START_HALF_WIDTH))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `numpy.random.SeedSequence(seed).generate_state(4, numpy.uint64)`, printed by NumPy 2.4.
    #[test]
    fn seed_sequence_matches_numpy() {
        let cases: [(u64, [u64; 4]); 3] = [
            (0, [15793235383387715774, 12390638538380655177, 2361836109651742017, 3188717715514472916]),
            (42, [11465652750463011511, 15382171918060459190, 9018504550953525431, 3703499796004394495]),
            (4294967301, [17996766564426832300, 12826844651305701079, 10630945381835142969, 6839746111962626529]),
        ];
        for (seed, expected) in cases {
            let mut w = [0u32; 8];
            seed_sequence_words(seed, &mut w);
            let got: [u64; 4] = std::array::from_fn(|i| w[2 * i] as u64 | ((w[2 * i + 1] as u64) << 32));
            assert_eq!(got, expected, "seed {seed}");
        }
    }

    /// `seeding.np_random(seed)[0].uniform(-0.05, 0.05, size=4)[:2]`, printed by NumPy 2.4.
    #[test]
    fn uniform_draws_match_numpy() {
        let cases: [(u64, [f64; 2]); 3] = [
            (0, [0.013696168732145436, -0.02302132862361297]),
            (42, [0.027395604855596334, -0.006112156024794771]),
            (9223372036854788153, [-0.0005813656631625461, 0.007601726532368888]),
        ];
        for (seed, expected) in cases {
            let mut rng = Pcg64::from_seed(seed);
            let got = [rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05)];
            assert_eq!(got, expected, "seed {seed}");
        }
    }

    /// Replaying a generator's outputs draws what the generator itself does, and reads exactly
    /// [`START_DRAWS`] of them.
    #[test]
    fn a_replay_of_the_outputs_is_the_generator() {
        for seed in [0, 42, 9223372036854788153] {
            let mut rng = Pcg64::from_seed(seed);
            let raw: Vec<u64> = (0..START_DRAWS).map(|_| rng.next_u64()).collect();
            let mut replay = Replay::new(&raw);
            assert_eq!(draw_start(&mut replay), draw_start(&mut Pcg64::from_seed(seed)), "seed {seed}");
            assert_eq!(replay.remaining(), 0);
        }
    }

    /// The start draw is that uniform over the box, in state order.
    #[test]
    fn draw_start_is_the_boxes_uniform_in_state_order() {
        let s = draw_start(&mut Pcg64::from_seed(0));
        assert_eq!(s[..2], [0.013696168732145436, -0.02302132862361297]);
        assert!(s.iter().all(|v| v.abs() <= START_HALF_WIDTH));
    }

    #[test]
    fn parts_round_trip() {
        let mut a = Pcg64::from_seed(7);
        a.next_u64();
        let (s, i) = a.to_parts();
        let mut b = Pcg64::from_parts(s, i).unwrap();
        assert_eq!(a.next_u64(), b.next_u64());
        assert!(Pcg64::from_parts(s, 2).is_none());
    }
}
