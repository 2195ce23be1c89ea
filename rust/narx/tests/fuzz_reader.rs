//! A seeded mutation fuzzer over the model reader: the parts a model file (or a pickled `NarxNet`)
//! holds are mutated at random, assembled as the binding's `NarxNet.from_parts` assembles them,
//! and validated; every accepted mutant then runs `predict`, `simulate` and `k_step` on a short
//! signal. Everything runs inside `catch_unwind`; the checks are listed at [`run_one`].
//!
//! (cargo-fuzz needs a nightly toolchain; this is the same loop on stable, as an ordinary test.)
//! The fast test runs a few thousand mutants; the long one, a couple of million:
//! `cargo test --release -p servo-narx --test fuzz_reader -- --ignored --nocapture`.

use nalgebra::DVector;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use servo_narx::{Lags, MapMinMax, NarxError, NarxModel, Network, Signal};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::BTreeMap;
use std::panic::{catch_unwind, AssertUnwindSafe};

/// Counts the bytes this thread asks for, so a check can bound what one call allocates.
struct Counting;

thread_local! {
    static ALLOCATED: Cell<usize> = const { Cell::new(0) };
}

fn note(bytes: usize) {
    // `try_with`: the allocator also runs while a thread's locals are being torn down.
    let _ = ALLOCATED.try_with(|a| a.set(a.get().saturating_add(bytes)));
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static COUNTING: Counting = Counting;

/// `f`'s result and the bytes it allocated on this thread (a realloc counts its new size).
fn allocated<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let before = ALLOCATED.with(Cell::get);
    let r = f();
    (r, ALLOCATED.with(Cell::get) - before)
}

/// What a model file holds: the arguments of the binding's `NarxNet.from_parts`.
#[derive(Debug, Clone)]
struct Parts {
    input_lags: usize,
    output_lags: Vec<usize>,
    n_inputs: usize,
    hidden: usize,
    weights: Vec<f64>,
    input_min: Vec<f64>,
    input_max: Vec<f64>,
    output_min: Vec<f64>,
    output_max: Vec<f64>,
    linear: bool,
    increment: bool,
}

/// The model the binding's `from_parts` builds (rust/python/src/narx.rs), validated: the outputs
/// are the output lags' count and the network's inputs the lags' regressor count.
fn from_parts(p: Parts) -> Result<NarxModel, NarxError> {
    let lags = Lags { input: p.input_lags, output: p.output_lags };
    let n_outputs = lags.output.len();
    let Some(n_in) = lags.checked_n_regressors(p.n_inputs) else {
        return Err(NarxError::Inconsistent { field: "output_lags", why: "the regressor count overflows".into() });
    };
    let model = NarxModel {
        n_inputs: p.n_inputs,
        n_outputs,
        input_map: MapMinMax { xmin: p.input_min, xmax: p.input_max },
        output_map: MapMinMax { xmin: p.output_min, xmax: p.output_max },
        network: Network {
            n_in,
            hidden: p.hidden,
            n_out: n_outputs,
            linear: p.linear,
            weights: DVector::from_vec(p.weights),
        },
        lags,
        increment: p.increment,
    };
    model.validate()?;
    Ok(model)
}

/// Valid models of every structure the library writes: paper, linear+tansig, ARX (no hidden
/// layer), increment, two inputs, lags of zero.
fn seeds(rng: &mut ChaCha8Rng) -> Vec<Parts> {
    // (input lags, output lags, inputs, hidden, linear, increment)
    type Shape = (usize, &'static [usize], usize, usize, bool, bool);
    let shapes: [Shape; 6] = [
        (1, &[1, 1, 1, 1], 1, 2, false, false),
        (2, &[2, 1], 1, 5, true, false),
        (2, &[2, 2], 1, 0, true, false),
        (2, &[2, 2, 1, 1], 1, 3, false, true),
        (3, &[1, 0], 2, 4, false, false),
        (0, &[3], 1, 2, true, true),
    ];
    shapes
        .iter()
        .map(|&(input_lags, output_lags, n_inputs, hidden, linear, increment)| {
            let n_out = output_lags.len();
            let r = input_lags * n_inputs + output_lags.iter().sum::<usize>();
            let n = Network::n_params_for(r, hidden, n_out, linear);
            let range = |rng: &mut ChaCha8Rng, k: usize| -> (Vec<f64>, Vec<f64>) {
                let lo: Vec<f64> = (0..k).map(|_| rng.random_range(-5.0..0.0)).collect();
                let hi = lo.iter().map(|l| l + rng.random_range(0.1..10.0)).collect();
                (lo, hi)
            };
            let (input_min, input_max) = range(rng, n_inputs);
            let (output_min, output_max) = range(rng, n_out);
            let p = Parts {
                input_lags,
                output_lags: output_lags.to_vec(),
                n_inputs,
                hidden,
                weights: (0..n).map(|_| rng.random_range(-1.0..1.0)).collect(),
                input_min,
                input_max,
                output_min,
                output_max,
                linear,
                increment,
            };
            from_parts(p.clone()).expect("the seeds are valid models");
            p
        })
        .collect()
}

/// A count read from a file: small, off by one, huge, or one that wraps `mul` times itself back
/// to `v` (`v + 2^(64 - a) m` where `2^a` divides `mul`), so a wrapping product would match.
fn count(rng: &mut ChaCha8Rng, v: usize, mul: usize) -> usize {
    match rng.random_range(0..10) {
        0 => 0,
        1 => 1,
        2 => v.wrapping_add(1),
        3 => v.wrapping_sub(1),
        4 => usize::MAX - rng.random_range(0..3),
        5 => (1usize << 63) + rng.random_range(0..16),
        6 => 1usize << rng.random_range(16..63),
        7 => rng.random::<u64>() as usize,
        8 => rng.random_range(2..64),
        _ => {
            let a = mul.trailing_zeros().clamp(1, 63);
            v.wrapping_add((rng.random_range(1..(1usize << 16)) | 1) << (64 - a))
        }
    }
}

/// An f64 read from a file: non-finite, extreme, tiny, or bit-flipped.
fn float(rng: &mut ChaCha8Rng, v: f64) -> f64 {
    match rng.random_range(0..9) {
        0 => f64::NAN,
        1 => f64::INFINITY,
        2 => f64::NEG_INFINITY,
        3 => [f64::MAX, -f64::MAX, 1e308, -1e308][rng.random_range(0..4)],
        4 => [f64::MIN_POSITIVE, 5e-324, -0.0, 0.0][rng.random_range(0..4)],
        5 => v * [1e300, -1.0, 1e-300, 2.0][rng.random_range(0..4)],
        _ => f64::from_bits(v.to_bits() ^ (1u64 << rng.random_range(0..64))),
    }
}

fn edit_floats(rng: &mut ChaCha8Rng, v: &mut Vec<f64>) {
    match rng.random_range(0..6) {
        0 => {
            v.pop();
        }
        1 => v.push(rng.random_range(-1.0..1.0)),
        2 => v.clear(),
        _ if !v.is_empty() => {
            let i = rng.random_range(0..v.len());
            v[i] = float(rng, v[i]);
        }
        _ => {}
    }
}

/// Weights for the count `p`'s sizes imply, when that is small: a mutant the validation should
/// accept, so the other parts' mutations reach `simulate`.
fn refit_weights(rng: &mut ChaCha8Rng, p: &mut Parts) {
    let r = Lags { input: p.input_lags, output: p.output_lags.clone() }.checked_n_regressors(p.n_inputs);
    let n = r.and_then(|r| Network::checked_n_params_for(r, p.hidden, p.output_lags.len(), p.linear));
    if let Some(n) = n.filter(|&n| n <= 4096) {
        p.weights.resize_with(n, || rng.random_range(-1.0..1.0));
    }
}

fn mutate(rng: &mut ChaCha8Rng, p: &mut Parts) {
    for _ in 0..rng.random_range(1..=3) {
        let n_out = p.output_lags.len();
        match rng.random_range(0..16) {
            0 => p.hidden = count(rng, p.hidden, p.input_lags.wrapping_mul(p.n_inputs).wrapping_add(1 + n_out)),
            1 => p.input_lags = count(rng, p.input_lags, p.n_inputs),
            2 => p.n_inputs = count(rng, p.n_inputs, p.input_lags),
            3 if n_out > 0 => {
                let i = rng.random_range(0..n_out);
                p.output_lags[i] = count(rng, p.output_lags[i], 1);
            }
            4 => {
                // One output more or fewer: the lags, and maybe the output maps with them.
                if rng.random_bool(0.5) {
                    p.output_lags.push(rng.random_range(0..4));
                } else {
                    p.output_lags.pop();
                }
                if rng.random_bool(0.5) {
                    p.output_min.resize(p.output_lags.len(), -1.0);
                    p.output_max.resize(p.output_lags.len(), 1.0);
                }
            }
            5 => {
                // A plausible small shape change with the weights refitted to it.
                match rng.random_range(0..4) {
                    0 => p.hidden = rng.random_range(0..6),
                    1 => p.input_lags = rng.random_range(0..4),
                    2 if n_out > 0 => {
                        let i = rng.random_range(0..n_out);
                        p.output_lags[i] = rng.random_range(0..4);
                    }
                    _ => {
                        p.n_inputs = rng.random_range(1..4);
                        p.input_min.resize(p.n_inputs, -1.0);
                        p.input_max.resize(p.n_inputs, 1.0);
                    }
                }
                refit_weights(rng, p);
            }
            6 | 7 => edit_floats(rng, &mut p.weights),
            8 => {
                let (lo, hi) = if rng.random_bool(0.5) {
                    (&mut p.input_min, &mut p.input_max)
                } else {
                    (&mut p.output_min, &mut p.output_max)
                };
                if !lo.is_empty() && lo.len() == hi.len() {
                    let i = rng.random_range(0..lo.len());
                    match rng.random_range(0..3) {
                        0 => std::mem::swap(&mut lo[i], &mut hi[i]),
                        1 => hi[i] = lo[i],
                        _ => hi[i] = lo[i] + 1e-300,
                    }
                }
            }
            9..=12 => {
                let which = rng.random_range(0..4);
                let v = [&mut p.input_min, &mut p.input_max, &mut p.output_min, &mut p.output_max];
                edit_floats(rng, v.into_iter().nth(which).expect("four maps"));
            }
            13 => p.linear = !p.linear,
            14 => p.increment = !p.increment,
            _ => {
                // Weights truncated or extended by many.
                let n = rng.random_range(0..64);
                if rng.random_bool(0.5) {
                    p.weights.truncate(p.weights.len().saturating_sub(n));
                } else {
                    p.weights.extend((0..n).map(|_| rng.random_range(-1.0..1.0)));
                }
            }
        }
    }
}

/// Weights and maps in a range where a short free run cannot overflow: what can be asserted
/// finite. (Validation accepts any finite weights, so a flipped exponent bit can give an
/// infinite output; refusing such a file is the checksum's job, not the reader's.)
fn moderate(m: &NarxModel) -> bool {
    let maps = [&m.input_map, &m.output_map];
    m.network.weights.iter().all(|w| w.abs() <= 1e3)
        && maps.iter().all(|map| {
            map.xmin
                .iter()
                .zip(&map.xmax)
                .all(|(lo, hi)| lo.abs() <= 1e6 && hi.abs() <= 1e6 && (hi == lo || hi - lo >= 1e-6))
        })
}

/// Counts over a run.
#[derive(Debug, Default)]
struct Tally {
    mutants: usize,
    accepted: usize,
    /// Accepted, moderate or not, with an output that is not finite (never a moderate one: that fails).
    non_finite: usize,
    rejected: BTreeMap<&'static str, usize>,
    panics: Vec<String>,
}

/// Rows of the fuzzing signal beyond the largest lag: free runs this short cannot overflow
/// from moderate weights.
const STEPS: usize = 8;

/// One mutant through the reader and, accepted, through `predict`, `simulate` and `k_step`.
/// Checks (each failure a panic, which the caller records):
/// - assembling and validating allocates at most 1 KiB (an error message) besides the parts;
/// - an accepted model's sizes are implied by its parts: `n_inputs` is the input maps' length,
///   the outputs the output maps' and lags', and the largest lag, the regressors and the hidden
///   neurons are each at most the number of weights;
/// - each call allocates at most what its signal and those sizes imply;
/// - output shapes are the documented ones, `k_step(k = 1)` is `predict` bit for bit, and the
///   one start of `k_step(k = T - L)` is `simulate`'s last row bit for bit;
/// - a moderate model's outputs are all finite.
fn run_one(p: Parts, rng: &mut ChaCha8Rng, tally: &mut Tally) {
    let given = (p.input_min.len(), p.output_min.len(), p.weights.len());
    let (result, bytes) = allocated(|| from_parts(p));
    assert!(bytes <= 1024, "the reader allocated {bytes} bytes beyond its parts");
    let m = match result {
        Ok(m) => m,
        Err(e) => {
            *tally.rejected.entry(e.field()).or_default() += 1;
            return;
        }
    };
    tally.accepted += 1;
    let (r, s, o, ni, l) = (m.network.n_in, m.network.hidden, m.n_outputs, m.n_inputs, m.max_lag());
    assert_eq!((ni, o), (given.0, given.1), "sizes not those of the maps");
    assert!(l <= given.2 && r <= given.2 && s <= given.2, "sizes beyond the weights: L {l}, r {r}, S {s}");
    let t = l + STEPS;
    let signal = |rng: &mut ChaCha8Rng, cols: usize| {
        Signal::new((0..t * cols).map(|_| rng.random_range(-3.0..3.0)).collect(), cols)
    };
    let (u, y) = (signal(rng, ni), signal(rng, o));
    let budget = 8 * (t * (ni + 3 * o) + r + s + o) + 1024;
    let (pred, b1) = allocated(|| m.predict(&u, &y));
    let (sim, b2) = allocated(|| m.simulate(&u, &y));
    let (one, b3) = allocated(|| m.k_step(&u, &y, 1));
    let (last, b4) = allocated(|| m.k_step(&u, &y, STEPS));
    let (none, b5) = allocated(|| m.k_step(&u, &y, t + 1));
    for b in [b1, b2, b3, b4, b5] {
        assert!(b <= budget, "a call allocated {b} bytes, over {budget} for {t} rows");
    }
    for (out, rows) in [(&pred, STEPS), (&sim, STEPS), (&one, STEPS), (&last, 1), (&none, 0)] {
        assert_eq!((out.cols, out.rows()), (o, rows), "output shape");
    }
    let bits = |s: &[f64]| s.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&one.data), bits(&pred.data), "k_step(1) is not predict");
    assert_eq!(bits(last.row(0)), bits(sim.row(STEPS - 1)), "k_step(T - L) is not the free run");
    let finite = [&pred, &sim, &last].iter().all(|s| s.data.iter().all(|v| v.is_finite()));
    if !finite {
        assert!(!moderate(&m), "a moderate model gave a non-finite output: {m:?}");
        tally.non_finite += 1;
    }
}

fn fuzz(seed: u64, mutants: usize) -> Tally {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let seeds = seeds(&mut rng);
    let mut tally = Tally::default();
    for i in 0..mutants {
        let mut p = seeds[i % seeds.len()].clone();
        mutate(&mut rng, &mut p);
        let shown = format!("{p:?}");
        tally.mutants += 1;
        let outcome = catch_unwind(AssertUnwindSafe(|| run_one(p, &mut rng, &mut tally)));
        if let Err(e) = outcome {
            let why = e.downcast_ref::<String>().cloned().or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()));
            tally.panics.push(format!("mutant {i}: {}: {shown}", why.unwrap_or_default()));
        }
    }
    tally
}

fn report(t: &Tally) -> String {
    format!(
        "{} mutants: {} accepted ({} with a non-finite output), {} rejected {:?}, {} panics",
        t.mutants,
        t.accepted,
        t.non_finite,
        t.rejected.values().sum::<usize>(),
        t.rejected,
        t.panics.len()
    )
}

#[test]
fn mutated_parts_never_panic() {
    let t = fuzz(13, 10_000);
    println!("{}", report(&t));
    assert!(t.panics.is_empty(), "{}\n{}", report(&t), t.panics.join("\n"));
    // The mutations reach both sides: enough accepted to exercise the runs, every check refusing some.
    assert!(t.accepted >= 1000, "{}", report(&t));
    for field in ["hidden", "weights", "mapminmax", "input_max", "output_max", "output_lags", "increment"] {
        assert!(t.rejected.get(field).is_some_and(|&n| n > 0), "nothing rejected for {field}: {}", report(&t));
    }
}

#[test]
#[ignore = "long: about 2 million mutants; run with --release"]
fn mutated_parts_never_panic_long() {
    let mutants = std::env::var("FUZZ_READER_MUTANTS").map_or(2_000_000, |v| v.parse().expect("a count"));
    let seed = std::env::var("FUZZ_READER_SEED").map_or(1, |v| v.parse().expect("a seed"));
    let t = fuzz(seed, mutants);
    println!("seed {seed}: {}", report(&t));
    assert!(
        t.panics.is_empty(),
        "{}\n{}",
        report(&t),
        t.panics.iter().take(20).cloned().collect::<Vec<_>>().join("\n")
    );
}
