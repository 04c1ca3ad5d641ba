//! Floats that survive JSON whatever their value. JSON has no infinities or NaN
//! (serde_json writes them as `null`, which then does not load), so these write a
//! finite float as a number (bit for bit, with serde_json's float_roundtrip) and the
//! others as "inf", "-inf" or "nan". Checkpoints keep every float this way.

use std::fmt;

use serde::{de, Deserialize, Deserializer, Serialize, Serializer};

/// Names of the non-finite floats.
const INFINITY: &str = "inf";
const NEG_INFINITY: &str = "-inf";
const NAN: &str = "nan";

/// A float that survives JSON whatever its value: finite ones as numbers (bit for
/// bit, with serde_json's float_roundtrip), the others by name.
macro_rules! json_float {
    ($name:ident, $float:ty, $serialize:ident) => {
        #[derive(Clone, Copy, Debug)]
        pub struct $name(pub $float);

        impl PartialEq for $name {
            /// Bit equality, so NaN equals itself and a round trip can be checked exactly.
            fn eq(&self, other: &Self) -> bool {
                self.0.to_bits() == other.0.to_bits() || (self.0.is_nan() && other.0.is_nan())
            }
        }

        impl Serialize for $name {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                match self.0 {
                    v if v.is_finite() => s.$serialize(v),
                    v if v.is_nan() => s.serialize_str(NAN),
                    v if v > 0.0 => s.serialize_str(INFINITY),
                    _ => s.serialize_str(NEG_INFINITY),
                }
            }
        }

        impl<'de> Deserialize<'de> for $name {
            fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                d.deserialize_any(FloatVisitor).map(|v| $name(v as $float))
            }
        }
    };
}

json_float!(JsonF64, f64, serialize_f64);
json_float!(JsonF32, f32, serialize_f32);

struct FloatVisitor;

impl de::Visitor<'_> for FloatVisitor {
    type Value = f64;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(f, "a number or one of \"{INFINITY}\", \"{NEG_INFINITY}\", \"{NAN}\"")
    }

    fn visit_f64<E: de::Error>(self, v: f64) -> Result<f64, E> {
        Ok(v)
    }

    fn visit_u64<E: de::Error>(self, v: u64) -> Result<f64, E> {
        Ok(v as f64)
    }

    fn visit_i64<E: de::Error>(self, v: i64) -> Result<f64, E> {
        Ok(v as f64)
    }

    fn visit_str<E: de::Error>(self, v: &str) -> Result<f64, E> {
        match v {
            INFINITY => Ok(f64::INFINITY),
            NEG_INFINITY => Ok(f64::NEG_INFINITY),
            NAN => Ok(f64::NAN),
            _ => Err(E::invalid_value(de::Unexpected::Str(v), &self)),
        }
    }
}

/// `#[serde(with)]` for an f64 field.
pub mod any_f64 {
    use super::*;

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        JsonF64(*v).serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        JsonF64::deserialize(d).map(|v| v.0)
    }
}

/// `#[serde(with)]` for a `Vec<f32>` field (weights, optimiser moments).
pub mod any_f32_vec {
    use super::*;

    pub fn serialize<S: Serializer>(v: &[f32], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(v.iter().map(|&x| JsonF32(x)))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f32>, D::Error> {
        Ok(Vec::<JsonF32>::deserialize(d)?.into_iter().map(|v| v.0).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize, Deserialize, PartialEq, Debug)]
    struct Both {
        #[serde(with = "any_f64")]
        x: f64,
        #[serde(with = "any_f32_vec")]
        v: Vec<f32>,
    }

    #[test]
    fn every_float_round_trips_bit_for_bit() {
        for x in [0.1, -2.5e-300, f64::INFINITY, f64::NEG_INFINITY, f64::MIN_POSITIVE, 1.0 / 3.0] {
            let v = vec![x as f32, f32::NAN, -0.0, f32::MAX];
            let text = serde_json::to_string(&Both { x, v: v.clone() }).unwrap();
            assert!(!text.contains("null"), "{text}");
            let back: Both = serde_json::from_str(&text).unwrap();
            assert_eq!(back.x.to_bits(), x.to_bits());
            assert!(back.v.iter().zip(&v).all(|(a, b)| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())));
        }
        assert!(serde_json::from_str::<Both>(r#"{"x":"lots","v":[]}"#).is_err());
    }
}
