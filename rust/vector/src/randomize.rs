//! Domain randomisation: physical parameters redrawn at every reset of a sub-env.

use crate::VecError;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use servo_plant::{Bound, ParamInfo, Params, PARAM_INFO};

/// How one parameter is drawn at each reset, uniformly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Spread {
    /// In `[lo, hi]`, in the parameter's own unit, the same for every sub-env.
    Range { lo: f64, hi: f64 },
    /// In `[p (1 - s), p (1 + s)]` around each sub-env's nominal value `p` (`s = 0.1` is +-10 %).
    Relative(f64),
}

impl Spread {
    /// A spread by kind: `("range", lo, hi)` or `("relative", s, _)`.
    pub fn from_kind(kind: &str, a: f64, b: f64) -> Result<Spread, VecError> {
        match kind {
            "range" => Ok(Spread::Range { lo: a, hi: b }),
            "relative" => Ok(Spread::Relative(a)),
            _ => Err(VecError::Unknown { field: "randomize kind", got: kind.into(), known: &["range", "relative"] }),
        }
    }
}

/// Which parameters are randomised, and how. Draws happen in the parameter table's order
/// ([`PARAM_INFO`]), whatever order the entries were given in, one uniform each.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Randomization {
    entries: Vec<(&'static ParamInfo, Spread)>,
}

/// One sub-env's resolved ranges: `(parameter name, lo, hi)` in table order.
pub(crate) type Ranges = Vec<(&'static str, f64, f64)>;

fn within(info: &ParamInfo, v: f64) -> bool {
    v.is_finite()
        && match info.bound {
            Bound::Positive => v > 0.0,
            Bound::NonNegative => v >= 0.0,
        }
}

fn bound_text(info: &ParamInfo) -> &'static str {
    match info.bound {
        Bound::Positive => "positive",
        Bound::NonNegative => "non-negative",
    }
}

impl Randomization {
    pub fn new() -> Self {
        Self::default()
    }

    /// Add one parameter by its short name (`"M"`, `"Bm"`, ...). Checks the name, duplicates, and
    /// that the spread is well formed and keeps inside the parameter's bound (`Spread::Range`
    /// here; `Spread::Relative` also when it meets each sub-env's nominal value).
    pub fn with(mut self, name: &str, spread: Spread) -> Result<Self, VecError> {
        let err = |why: String| VecError::Randomization { name: name.to_string(), why };
        let info = PARAM_INFO
            .iter()
            .find(|p| p.name == name)
            .ok_or_else(|| VecError::Param(servo_plant::ParamError::Unknown { name: name.to_string() }))?;
        if self.entries.iter().any(|(p, _)| p.name == name) {
            return Err(err("given twice".into()));
        }
        match spread {
            Spread::Range { lo, hi } => {
                if lo.is_nan() || hi.is_nan() || lo > hi {
                    return Err(err(format!("range ({lo}, {hi}) needs lo <= hi")));
                }
                for v in [lo, hi] {
                    if !within(info, v) {
                        return Err(err(format!(
                            "range ({lo}, {hi}) leaves the bound of `{name}` ({}, {}): it must be {} and finite",
                            info.description,
                            info.unit,
                            bound_text(info)
                        )));
                    }
                }
            }
            Spread::Relative(s) => {
                let max_ok = match info.bound {
                    Bound::Positive => s < 1.0,
                    Bound::NonNegative => s <= 1.0,
                };
                if !(s.is_finite() && s >= 0.0 && max_ok) {
                    let limit = if info.bound == Bound::Positive { "[0, 1)" } else { "[0, 1]" };
                    return Err(err(format!(
                        "relative spread must be in {limit} to keep `{name}` {}, got {s}",
                        bound_text(info)
                    )));
                }
            }
        }
        self.entries.push((info, spread));
        let order = |p: &ParamInfo| PARAM_INFO.iter().position(|q| q.name == p.name).unwrap_or(usize::MAX);
        self.entries.sort_by_key(|(p, _)| order(p));
        Ok(self)
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// `(name, spread)` in table order.
    pub fn entries(&self) -> impl Iterator<Item = (&'static str, Spread)> + '_ {
        self.entries.iter().map(|(p, s)| (p.name, *s))
    }

    /// Absolute ranges around one sub-env's nominal parameters.
    pub(crate) fn resolve(&self, nominal: &Params) -> Result<Ranges, VecError> {
        self.entries
            .iter()
            .map(|(info, spread)| {
                let p = nominal.get(info.name)?;
                match *spread {
                    Spread::Range { lo, hi } => Ok((info.name, lo, hi)),
                    Spread::Relative(s) => {
                        let (lo, hi) = (p * (1.0 - s), p * (1.0 + s));
                        if lo == hi && s > 0.0 {
                            return Err(VecError::Randomization {
                                name: info.name.to_string(),
                                why: format!(
                                    "a relative spread around the nominal value {p} is empty; give a range (lo, hi) instead"
                                ),
                            });
                        }
                        Ok((info.name, lo, hi))
                    }
                }
            })
            .collect()
    }
}

/// `nominal` with every randomised parameter redrawn from `rng`, one uniform each in table order.
pub(crate) fn sample(nominal: &Params, ranges: &Ranges, rng: &mut ChaCha8Rng) -> Params {
    let mut p = *nominal;
    for &(name, lo, hi) in ranges {
        let u: f64 = rng.random();
        // lo + (hi - lo) u stays within [lo, hi] up to one rounding, hence inside the bound that
        // `Randomization::with` checked lo and hi against; `set` re-checks it anyway.
        let v = (lo + (hi - lo) * u).clamp(lo, hi);
        p.set(name, v).expect("a value in a checked range is inside the bound");
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn bad_entries_are_named() {
        let r = Randomization::new();
        let e = r.clone().with("Q", Spread::Relative(0.1)).unwrap_err();
        assert!(e.to_string().contains("`Q`"), "{e}");
        let e = r.clone().with("M", Spread::Range { lo: 2.0, hi: 1.0 }).unwrap_err();
        assert!(e.to_string().contains("`M`") && e.to_string().contains("lo <= hi"), "{e}");
        let e = r.clone().with("M", Spread::Range { lo: 0.0, hi: 1.0 }).unwrap_err();
        assert!(e.to_string().contains("positive"), "{e}");
        assert!(r.clone().with("Bm", Spread::Range { lo: 0.0, hi: 1.0 }).is_ok());
        assert!(r.clone().with("M", Spread::Relative(1.0)).is_err());
        assert!(r.clone().with("Bm", Spread::Relative(1.0)).is_ok());
        assert!(r.clone().with("M", Spread::Relative(f64::NAN)).is_err());
        let twice = r.with("M", Spread::Relative(0.1)).unwrap().with("M", Spread::Relative(0.2));
        assert!(twice.unwrap_err().to_string().contains("twice"));
    }

    #[test]
    fn relative_spread_around_zero_is_refused_at_resolve() {
        let r = Randomization::new().with("J", Spread::Relative(0.5)).unwrap();
        let e = r.resolve(&Params::PAPER).unwrap_err();
        assert!(e.to_string().contains("`J`") && e.to_string().contains("range"), "{e}");
    }

    #[test]
    fn draws_stay_in_range_in_table_order() {
        let r = Randomization::new()
            .with("Bm", Spread::Range { lo: 0.01, hi: 0.1 })
            .unwrap()
            .with("M", Spread::Relative(0.2))
            .unwrap();
        assert_eq!(r.entries().map(|(n, _)| n).collect::<Vec<_>>(), ["M", "Bm"]);
        let ranges = r.resolve(&Params::PAPER).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..1000 {
            let p = sample(&Params::PAPER, &ranges, &mut rng);
            assert!((0.01..=0.1).contains(&p.motor_friction));
            assert!((1.094 * 0.8..=1.094 * 1.2).contains(&p.cart_mass));
            assert_eq!(p.length, Params::PAPER.length);
        }
    }
}
