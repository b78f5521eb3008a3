//! Integer fields that also take a whole number written as a float
//! (`17.0`): JSON has one number type, and JSON Schema counts `17.0` as an
//! integer, so a client that writes its IDs or sizes through floats (as
//! JavaScript and many JSON libraries may) is not refused. A number with a
//! fraction, or out of the field's range, is still refused, naming the
//! field. Use with `#[serde(deserialize_with = "crate::whole::de")]`
//! (`crate::whole::option` for an `Option`).

use std::fmt;
use std::marker::PhantomData;

use serde::de::{self, Deserializer, Visitor};

/// A whole number of type `T`, from an integer or an integral float.
pub fn de<'de, D, T>(d: D) -> Result<T, D::Error>
where
    D: Deserializer<'de>,
    T: TryFrom<i128>,
{
    d.deserialize_any(Whole(PhantomData))
}

/// [`de()`] for an optional field (`null` is `None`).
pub fn option<'de, D, T>(d: D) -> Result<Option<T>, D::Error>
where
    D: Deserializer<'de>,
    T: TryFrom<i128>,
{
    d.deserialize_option(MaybeWhole(PhantomData))
}

struct Whole<T>(PhantomData<T>);

impl<T: TryFrom<i128>> Whole<T> {
    fn fit<E: de::Error>(v: i128) -> Result<T, E> {
        T::try_from(v).map_err(|_| {
            E::custom(format!(
                "{v} is out of range for {}",
                std::any::type_name::<T>()
            ))
        })
    }
}

impl<T: TryFrom<i128>> Visitor<'_> for Whole<T> {
    type Value = T;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(f, "a whole number ({})", std::any::type_name::<T>())
    }

    fn visit_u64<E: de::Error>(self, v: u64) -> Result<T, E> {
        Self::fit(i128::from(v))
    }

    fn visit_i64<E: de::Error>(self, v: i64) -> Result<T, E> {
        Self::fit(i128::from(v))
    }

    fn visit_f64<E: de::Error>(self, v: f64) -> Result<T, E> {
        // Every float of magnitude below 2^127 converts to i128 exactly
        // when it is whole; the round trip tells.
        let whole = v as i128;
        if v.is_finite() && whole as f64 == v && v.abs() < 1.7e38 {
            Self::fit(whole)
        } else {
            Err(E::invalid_value(de::Unexpected::Float(v), &self))
        }
    }
}

struct MaybeWhole<T>(PhantomData<T>);

impl<'de, T: TryFrom<i128>> Visitor<'de> for MaybeWhole<T> {
    type Value = Option<T>;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(f, "a whole number ({}) or null", std::any::type_name::<T>())
    }

    fn visit_none<E: de::Error>(self) -> Result<Option<T>, E> {
        Ok(None)
    }

    fn visit_unit<E: de::Error>(self) -> Result<Option<T>, E> {
        Ok(None)
    }

    fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<Option<T>, D::Error> {
        de(d).map(Some)
    }
}

#[cfg(test)]
mod tests {
    use serde::Deserialize;

    #[derive(Debug, Deserialize)]
    struct Fields {
        #[serde(deserialize_with = "super::de")]
        id: u64,
        #[serde(deserialize_with = "super::de")]
        ordinal: i32,
        #[serde(default, deserialize_with = "super::option")]
        at: Option<u64>,
    }

    fn parse(text: &str) -> Result<Fields, String> {
        serde_json::from_str(text).map_err(|e| e.to_string())
    }

    #[test]
    fn integers_and_whole_floats_are_taken() {
        let f = parse(r#"{"id": 17, "ordinal": -2, "at": 5}"#).unwrap();
        assert_eq!((f.id, f.ordinal, f.at), (17, -2, Some(5)));
        let f = parse(r#"{"id": 17.0, "ordinal": -2.0, "at": 1.7e12}"#).unwrap();
        assert_eq!((f.id, f.ordinal, f.at), (17, -2, Some(1_700_000_000_000)));
        let f = parse(r#"{"id": 18446744073709551615, "ordinal": 0, "at": null}"#).unwrap();
        assert_eq!((f.id, f.at), (u64::MAX, None));
        assert_eq!(parse(r#"{"id": 1, "ordinal": 0}"#).unwrap().at, None);
    }

    #[test]
    fn fractions_and_out_of_range_numbers_are_refused() {
        for (text, says) in [
            (r#"{"id": 17.5, "ordinal": 0}"#, "17.5"),
            (r#"{"id": -1, "ordinal": 0}"#, "out of range"),
            (r#"{"id": 1, "ordinal": 2147483648}"#, "out of range"),
            (r#"{"id": 1e300, "ordinal": 0}"#, "whole number"),
            (r#"{"id": "1", "ordinal": 0}"#, "whole number"),
        ] {
            let e = parse(text).unwrap_err();
            assert!(e.contains(says), "{text}: {e}");
        }
    }
}
