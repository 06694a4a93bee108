//! The checks: one function per rule, each naming the field and the value it refused.

use std::fmt;

use crate::field::InvalidField;

/// A number a check can compare: the integer types and the floats. A float passes a check
/// only when it is finite.
pub trait Value: Copy + PartialOrd + fmt::Display {
    /// Zero of the type.
    const ZERO: Self;

    /// Whether the value is a number that may pass a check at all: finite for a float
    /// (not NaN, not ±∞), always for an integer.
    fn is_finite(self) -> bool;
}

macro_rules! integer_values {
    ($($t:ty),*) => {$(
        impl Value for $t {
            const ZERO: Self = 0;

            fn is_finite(self) -> bool {
                true
            }
        }
    )*};
}

integer_values!(
    u8, u16, u32, u64, u128, usize, i8, i16, i32, i64, i128, isize
);

impl Value for f32 {
    const ZERO: Self = 0.0;

    fn is_finite(self) -> bool {
        f32::is_finite(self)
    }
}

impl Value for f64 {
    const ZERO: Self = 0.0;

    fn is_finite(self) -> bool {
        f64::is_finite(self)
    }
}

/// `Ok` when `ok`, else the error about `field` with `message()` (built only then).
fn check(
    ok: bool,
    field: impl Into<String>,
    message: impl FnOnce() -> String,
) -> Result<(), InvalidField> {
    if ok {
        Ok(())
    } else {
        Err(InvalidField::new(field, message()))
    }
}

/// `value > 0`: "must be a positive number, got {value}".
pub fn positive<T: Value>(field: impl Into<String>, value: T) -> Result<(), InvalidField> {
    check(value.is_finite() && value > T::ZERO, field, || {
        format!("must be a positive number, got {value}")
    })
}

/// `value ≥ 0`: "must be a non-negative number, got {value}".
pub fn non_negative<T: Value>(field: impl Into<String>, value: T) -> Result<(), InvalidField> {
    check(value.is_finite() && value >= T::ZERO, field, || {
        format!("must be a non-negative number, got {value}")
    })
}

/// `value ≥ min`: "must be at least {min}, got {value}".
pub fn at_least<T: Value>(field: impl Into<String>, value: T, min: T) -> Result<(), InvalidField> {
    check(value.is_finite() && value >= min, field, || {
        format!("must be at least {min}, got {value}")
    })
}

/// `value ≤ max`: "must be at most {max}, got {value}".
pub fn at_most<T: Value>(field: impl Into<String>, value: T, max: T) -> Result<(), InvalidField> {
    check(value.is_finite() && value <= max, field, || {
        format!("must be at most {max}, got {value}")
    })
}

/// `value > bound`: "must be greater than {bound}, got {value}".
pub fn greater_than<T: Value>(
    field: impl Into<String>,
    value: T,
    bound: T,
) -> Result<(), InvalidField> {
    check(value.is_finite() && value > bound, field, || {
        format!("must be greater than {bound}, got {value}")
    })
}

/// `value < bound`: "must be less than {bound}, got {value}".
pub fn less_than<T: Value>(
    field: impl Into<String>,
    value: T,
    bound: T,
) -> Result<(), InvalidField> {
    check(value.is_finite() && value < bound, field, || {
        format!("must be less than {bound}, got {value}")
    })
}

/// `low ≤ value ≤ high` (a closed range): "must be in [{low}, {high}], got {value}".
pub fn in_range<T: Value>(
    field: impl Into<String>,
    value: T,
    low: T,
    high: T,
) -> Result<(), InvalidField> {
    check(
        value.is_finite() && low <= value && value <= high,
        field,
        || format!("must be in [{low}, {high}], got {value}"),
    )
}

/// `condition`, a rule no single-value check states (a relation between fields, a divisor,
/// a format), with `message` saying what `field` must be and what it is.
pub fn require(
    condition: bool,
    field: impl Into<String>,
    message: impl Into<String>,
) -> Result<(), InvalidField> {
    if condition {
        Ok(())
    } else {
        Err(InvalidField::new(field, message))
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    fn message(result: Result<(), InvalidField>) -> String {
        result.unwrap_err().to_string()
    }

    #[test]
    fn each_check_names_the_field_the_rule_and_the_value() {
        assert_eq!(
            message(positive("grasp.push_distance_m", -1.0f32)),
            "`grasp.push_distance_m`: must be a positive number, got -1"
        );
        assert_eq!(
            message(non_negative("physics.gravity_m_s2", -9.81f32)),
            "`physics.gravity_m_s2`: must be a non-negative number, got -9.81"
        );
        assert_eq!(
            message(at_least("learner.batch_size", 0usize, 1)),
            "`learner.batch_size`: must be at least 1, got 0"
        );
        assert_eq!(
            message(at_most("physics.timestep_s", 0.05f32, 0.02)),
            "`physics.timestep_s`: must be at most 0.02, got 0.05"
        );
        assert_eq!(
            message(greater_than("perception.match_gate_m", 0.01f32, 0.01)),
            "`perception.match_gate_m`: must be greater than 0.01, got 0.01"
        );
        assert_eq!(
            message(less_than("learner.optimiser.momentum", 1.0f64, 1.0)),
            "`learner.optimiser.momentum`: must be less than 1, got 1"
        );
        assert_eq!(
            message(in_range("learner.gamma", 1.5f64, 0.0, 1.0)),
            "`learner.gamma`: must be in [0, 1], got 1.5"
        );
        assert_eq!(
            message(require(
                false,
                "train.epsilon.floor",
                "must not exceed 0.5, got 0.6"
            )),
            "`train.epsilon.floor`: must not exceed 0.5, got 0.6"
        );
    }

    #[test]
    fn values_that_satisfy_the_rule_pass() {
        positive("a", 1e-9f64).unwrap();
        positive("a", 1u32).unwrap();
        non_negative("a", 0.0f32).unwrap();
        non_negative("a", -0.0f64).unwrap();
        non_negative("a", 0u64).unwrap();
        at_least("a", 1usize, 1).unwrap();
        at_least("a", -3i64, -3).unwrap();
        at_most("a", 0.0f32, 0.0).unwrap();
        greater_than("a", 2u32, 1).unwrap();
        less_than("a", 0.999f64, 1.0).unwrap();
        in_range("a", 0.0f64, 0.0, 1.0).unwrap();
        in_range("a", 1.0f64, 0.0, 1.0).unwrap();
        in_range("a", 8u32, 8, 4096).unwrap();
        require(true, "a", "never built").unwrap();
    }

    #[test]
    fn zero_and_the_bounds_fail_where_the_rule_is_strict() {
        assert!(positive("a", 0.0f32).is_err());
        assert!(positive("a", 0usize).is_err());
        assert!(non_negative("a", -1i64).is_err());
        assert!(greater_than("a", 1u32, 1).is_err());
        assert!(less_than("a", 1.0f64, 1.0).is_err());
        assert!(in_range("a", 4097u32, 8, 4096).is_err());
        assert!(in_range("a", -1e-12f64, 0.0, 1.0).is_err());
    }

    #[test]
    fn nan_and_infinities_fail_every_float_check() {
        for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert!(positive("a", v).is_err(), "{v}");
            assert!(non_negative("a", v).is_err(), "{v}");
            assert!(at_least("a", v, f64::MIN).is_err(), "{v}");
            assert!(at_most("a", v, f64::MAX).is_err(), "{v}");
            assert!(greater_than("a", v, f64::MIN).is_err(), "{v}");
            assert!(less_than("a", v, f64::MAX).is_err(), "{v}");
            assert!(in_range("a", v, f64::MIN, f64::MAX).is_err(), "{v}");
        }
        for v in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            assert!(positive("a", v).is_err(), "{v}");
            assert!(non_negative("a", v).is_err(), "{v}");
            assert!(in_range("a", v, f32::MIN, f32::MAX).is_err(), "{v}");
        }
        assert_eq!(
            message(positive("learner.optimiser.learning_rate", f64::NAN)),
            "`learner.optimiser.learning_rate`: must be a positive number, got NaN"
        );
        assert_eq!(
            message(at_most("reward.target_lost", f32::NEG_INFINITY, 0.0)),
            "`reward.target_lost`: must be at most 0, got -inf"
        );
    }

    #[test]
    fn the_field_may_be_built_at_run_time() {
        let i = 3;
        let err = non_negative(format!("updates[{i}].priority"), -1.0f64).unwrap_err();
        assert_eq!(err.field, "updates[3].priority");
    }

    proptest! {
        #[test]
        fn in_range_passes_exactly_the_finite_values_between_the_bounds(
            v in prop::num::f64::ANY,
            a in -1e6f64..1e6,
            b in -1e6f64..1e6,
        ) {
            let (low, high) = if a <= b { (a, b) } else { (b, a) };
            let result = in_range("x.y", v, low, high);
            prop_assert_eq!(result.is_ok(), v.is_finite() && low <= v && v <= high);
            if let Err(err) = result {
                prop_assert_eq!(err.field.as_str(), "x.y");
                prop_assert!(err.message.ends_with(&format!("got {v}")), "{}", err.message);
            }
        }

        #[test]
        fn the_one_sided_checks_agree_with_the_comparisons(
            v in prop::num::f64::ANY,
            bound in -1e6f64..1e6,
        ) {
            let finite = v.is_finite();
            prop_assert_eq!(at_least("x", v, bound).is_ok(), finite && v >= bound);
            prop_assert_eq!(at_most("x", v, bound).is_ok(), finite && v <= bound);
            prop_assert_eq!(greater_than("x", v, bound).is_ok(), finite && v > bound);
            prop_assert_eq!(less_than("x", v, bound).is_ok(), finite && v < bound);
            prop_assert_eq!(positive("x", v).is_ok(), finite && v > 0.0);
            prop_assert_eq!(non_negative("x", v).is_ok(), finite && v >= 0.0);
            // positive implies non-negative; in_range is at_least and at_most together.
            if positive("x", v).is_ok() {
                prop_assert!(non_negative("x", v).is_ok());
            }
            prop_assert_eq!(
                in_range("x", v, bound, bound + 1.0).is_ok(),
                at_least("x", v, bound).is_ok() && at_most("x", v, bound + 1.0).is_ok()
            );
        }

        #[test]
        fn integer_checks_agree_with_the_comparisons(v in any::<i64>(), min in any::<i64>()) {
            prop_assert_eq!(at_least("n", v, min).is_ok(), v >= min);
            prop_assert_eq!(at_most("n", v, min).is_ok(), v <= min);
            prop_assert_eq!(positive("n", v).is_ok(), v > 0);
            let err = at_least("n", v, min).err();
            if let Some(err) = err {
                prop_assert_eq!(err.message, format!("must be at least {min}, got {v}"));
            }
        }
    }
}
