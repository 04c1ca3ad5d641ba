//! Valid config values as data. Each section lists every numeric field with the
//! range it may take ([`Field`], the bound's reason in a comment beside it) and the
//! rules between fields ([`Rule`]); [`check`] turns the first violation into one
//! line naming the key, the value and what is valid, as bad input (exit 2).
//! `--set` looks its keys up in the same table, so a value is refused the same way
//! whether it comes from the command line or from a config.toml edited by hand.

use std::fmt;

use crate::cli::bad_input;

/// The valid values of one numeric field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Valid {
    /// Whole numbers in `min..=max`.
    Whole { min: u64, max: u64 },
    /// Finite numbers from `min` (excluded when `open_min`) to `max` (included).
    Real { min: f64, max: f64, open_min: bool },
}

impl Valid {
    pub const fn whole(min: u64, max: u64) -> Valid {
        Valid::Whole { min, max }
    }

    /// `[min, max]`.
    pub const fn real(min: f64, max: f64) -> Valid {
        Valid::Real { min, max, open_min: false }
    }

    /// `(min, max]`.
    pub const fn above(min: f64, max: f64) -> Valid {
        Valid::Real { min, max, open_min: true }
    }

    /// A probability: `[0, 1]`.
    pub const PROBABILITY: Valid = Valid::real(0.0, 1.0);

    pub fn is_whole(&self) -> bool {
        matches!(self, Valid::Whole { .. })
    }

    /// Whether `value` is valid. NaN and infinities never are.
    pub fn admits(&self, value: Num) -> bool {
        match (*self, value) {
            (Valid::Whole { min, max }, Num::Whole(v)) => (min as i128..=max as i128).contains(&v),
            (Valid::Whole { .. }, Num::Real(_)) => false,
            (Valid::Real { min, max, open_min }, v) => {
                let v = v.as_f64();
                v.is_finite() && v <= max && if open_min { v > min } else { v >= min }
            }
        }
    }
}

impl fmt::Display for Valid {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Valid::Whole { min, max } => write!(f, "{min}..={max}"),
            Valid::Real { min, max, open_min } => write!(f, "{}{min}, {max}]", if open_min { "(" } else { "[" }),
        }
    }
}

/// A field's value as the checks see it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Num {
    /// Wide enough for every integer field and for negative `--set` values.
    Whole(i128),
    Real(f64),
}

impl Num {
    pub fn as_f64(self) -> f64 {
        match self {
            Num::Whole(v) => v as f64,
            Num::Real(v) => v,
        }
    }
}

impl fmt::Display for Num {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Num::Whole(v) => write!(f, "{v}"),
            // Debug keeps exponents short (1e39, not 39 digits) and prints inf and NaN.
            Num::Real(v) => write!(f, "{v:?}"),
        }
    }
}

macro_rules! num_from {
    ($variant:ident as $wide:ty: $($t:ty),*) => {
        $(impl From<$t> for Num {
            fn from(v: $t) -> Num {
                Num::$variant(v as $wide)
            }
        })*
    };
}
num_from!(Whole as i128: u32, u64, usize);
num_from!(Real as f64: f32, f64);

/// One numeric field: its full key (`ga.population`), its value (None where the
/// field is unset: an `Option` that is None, another variant of an enum) and its
/// valid range. Unset fields stay in the table so `--set` finds their range.
#[derive(Clone, Debug, PartialEq)]
pub struct Field {
    pub key: &'static str,
    pub value: Option<Num>,
    pub valid: Valid,
}

impl Field {
    pub fn new(key: &'static str, value: impl Into<Num>, valid: Valid) -> Field {
        Field { key, value: Some(value.into()), valid }
    }

    pub fn maybe(key: &'static str, value: Option<impl Into<Num>>, valid: Valid) -> Field {
        Field { key, value: value.map(Into::into), valid }
    }

    /// The line that refuses `shown` (the value as the user wrote it) for this field.
    pub fn refusal(&self, shown: impl fmt::Display) -> String {
        format!("{} = {shown} is out of range: {}", self.key, self.valid)
    }

    /// Refuses the value as bad input where it is out of range.
    pub fn check(&self) -> anyhow::Result<()> {
        match self.value {
            Some(v) if !self.valid.admits(v) => Err(bad_input(self.refusal(v))),
            _ => Ok(()),
        }
    }
}

/// A rule a value or several values together must keep, with the line that says so.
#[derive(Clone, Debug, PartialEq)]
pub struct Rule {
    pub holds: bool,
    pub says: String,
}

impl Rule {
    pub fn new(holds: bool, says: impl FnOnce() -> String) -> Rule {
        Rule { holds, says: if holds { String::new() } else { says() } }
    }
}

/// A config section: its numeric fields with their ranges, and its rules.
pub trait Section {
    /// Every numeric field, in the struct's order, set or not.
    fn fields(&self) -> Vec<Field>;

    /// Rules between fields, and checks of fields that are not numbers.
    fn rules(&self) -> Vec<Rule> {
        Vec::new()
    }

    /// The first violation of a range, then of a rule, as bad input.
    fn check(&self) -> anyhow::Result<()> {
        for field in self.fields() {
            field.check()?;
        }
        match self.rules().into_iter().find(|r| !r.holds) {
            Some(rule) => Err(bad_input(rule.says)),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_admit_finite_values_within_them_and_print_as_written() {
        let whole = Valid::whole(2, 10_000);
        assert!(whole.admits(Num::Whole(2)) && whole.admits(Num::Whole(10_000)));
        assert!(!whole.admits(Num::Whole(1)) && !whole.admits(Num::Whole(-5)) && !whole.admits(Num::Real(3.0)));
        assert_eq!(whole.to_string(), "2..=10000");
        let rate = Valid::above(0.0, 1.0);
        assert!(rate.admits(Num::Real(1.0)) && rate.admits(Num::Whole(1)));
        assert!(!rate.admits(Num::Real(0.0)) && !rate.admits(Num::Real(f64::NAN)) && !rate.admits(Num::Real(f64::INFINITY)));
        assert_eq!(rate.to_string(), "(0, 1]");
        assert_eq!(Valid::PROBABILITY.to_string(), "[0, 1]");
        assert_eq!(Num::from(1e39f64).to_string(), "1e39");
        assert_eq!(Num::from(f64::INFINITY).to_string(), "inf");
    }

    #[test]
    fn a_section_refuses_with_one_line_as_bad_input() {
        struct Demo(usize, Option<f32>);
        impl Section for Demo {
            fn fields(&self) -> Vec<Field> {
                vec![Field::new("demo.n", self.0, Valid::whole(1, 10)), Field::maybe("demo.clip", self.1, Valid::above(0.0, 5.0))]
            }
            fn rules(&self) -> Vec<Rule> {
                vec![Rule::new(self.0 != 7, || format!("demo.n = {} is unlucky", self.0))]
            }
        }
        Demo(3, None).check().unwrap();
        let err = Demo(11, None).check().unwrap_err();
        assert_eq!(err.to_string(), "demo.n = 11 is out of range: 1..=10");
        assert!(crate::cli::is_bad_input(&err));
        assert_eq!(Demo(3, Some(f32::INFINITY)).check().unwrap_err().to_string(), "demo.clip = inf is out of range: (0, 5]");
        assert_eq!(Demo(7, Some(1.0)).check().unwrap_err().to_string(), "demo.n = 7 is unlucky");
    }
}
