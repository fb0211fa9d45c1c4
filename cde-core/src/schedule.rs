//! DrQ-v2's schedules: a value that changes with the agent step, written as a short string in a
//! config (`"0.2"`, `"linear(1.0,0.1,100000)"`, `"step_linear(1.0,0.5,1000,0.1,5000)"`).
//!
//! Parsing and evaluation follow `drqv2:utils.py::schedule`: the argument is the **agent step**
//! (`global_step` in `drqv2:train.py`), not the frame count. The one deliberate
//! difference: DrQ-v2's regular expressions accept trailing text and a zero duration (which
//! divides by zero); here both are errors that quote the input.

use std::fmt;
use std::str::FromStr;

/// A malformed schedule string.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error(
    "invalid schedule `{input}`: {reason}; expected a number, `linear(init,final,duration)` or \
     `step_linear(init,final1,duration1,final2,duration2)`"
)]
pub struct ScheduleError {
    /// The string as it was given.
    pub input: String,
    /// What is wrong with it.
    pub reason: String,
}

/// A value as a function of the agent step, with DrQ-v2's three forms.
///
/// ```
/// use cde_core::Schedule;
///
/// let stddev: Schedule = "linear(1.0,0.1,100000)".parse()?;
/// assert_eq!(stddev.value(0), 1.0);
/// assert!((stddev.value(50_000) - 0.55).abs() < 1e-12);
/// assert_eq!(stddev.value(200_000), 0.1);
/// # Ok::<(), cde_core::ScheduleError>(())
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Schedule {
    /// The same value at every step.
    Constant(f64),
    /// From `init` at step 0 to `final_value` at step `duration`, constant afterwards.
    Linear {
        /// Value at step 0.
        init: f64,
        /// Value from step `duration` on.
        final_value: f64,
        /// Agent steps the ramp takes (> 0).
        duration: f64,
    },
    /// Two ramps one after the other: `init` to `final1` over `duration1` steps, then `final1` to
    /// `final2` over the next `duration2` steps.
    StepLinear {
        /// Value at step 0.
        init: f64,
        /// Value at step `duration1`.
        final1: f64,
        /// Agent steps of the first ramp (> 0).
        duration1: f64,
        /// Value from step `duration1 + duration2` on.
        final2: f64,
        /// Agent steps of the second ramp (> 0).
        duration2: f64,
    },
}

fn lerp(from: f64, to: f64, mix: f64) -> f64 {
    (1.0 - mix) * from + mix * to
}

impl Schedule {
    /// The value at agent step `step`, exactly as `drqv2:utils.py::schedule` computes it.
    pub fn value(&self, step: u64) -> f64 {
        let step = step as f64;
        match *self {
            Schedule::Constant(value) => value,
            Schedule::Linear { init, final_value, duration } => {
                lerp(init, final_value, (step / duration).clamp(0.0, 1.0))
            }
            Schedule::StepLinear { init, final1, duration1, final2, duration2 } => {
                if step <= duration1 {
                    lerp(init, final1, (step / duration1).clamp(0.0, 1.0))
                } else {
                    lerp(final1, final2, ((step - duration1) / duration2).clamp(0.0, 1.0))
                }
            }
        }
    }

    /// Parses the DrQ-v2 notation; see [`Schedule`] for the forms.
    pub fn parse(input: &str) -> Result<Schedule, ScheduleError> {
        let error = |reason: String| ScheduleError { input: input.to_owned(), reason };
        let text = input.trim();
        if text.is_empty() {
            return Err(error("the string is empty".to_owned()));
        }
        let Some(open) = text.find('(') else {
            let value = parse_number(text).map_err(error)?;
            return Ok(Schedule::Constant(value));
        };
        let name = text[..open].trim();
        let Some(inner) = text[open + 1..].strip_suffix(')') else {
            return Err(error("it does not end with `)`".to_owned()));
        };
        let args = inner.split(',').map(parse_number).collect::<Result<Vec<f64>, String>>();
        let args = args.map_err(error)?;
        let expect_args = |count: usize| {
            if args.len() == count {
                Ok(())
            } else {
                Err(error(format!("`{name}` takes {count} arguments, got {}", args.len())))
            }
        };
        let positive = |what: &str, value: f64| {
            if value > 0.0 {
                Ok(value)
            } else {
                Err(error(format!("{what} must be > 0 steps, got {value}")))
            }
        };
        match name {
            "linear" => {
                expect_args(3)?;
                Ok(Schedule::Linear {
                    init: args[0],
                    final_value: args[1],
                    duration: positive("duration", args[2])?,
                })
            }
            "step_linear" => {
                expect_args(5)?;
                Ok(Schedule::StepLinear {
                    init: args[0],
                    final1: args[1],
                    duration1: positive("duration1", args[2])?,
                    final2: args[3],
                    duration2: positive("duration2", args[4])?,
                })
            }
            other => Err(error(format!("unknown schedule `{other}`"))),
        }
    }
}

fn parse_number(text: &str) -> Result<f64, String> {
    let text = text.trim();
    match text.parse::<f64>() {
        Ok(value) if value.is_finite() => Ok(value),
        Ok(value) => Err(format!("`{text}` is {value}, not a finite number")),
        Err(_) => Err(format!("`{text}` is not a number")),
    }
}

impl FromStr for Schedule {
    type Err = ScheduleError;

    fn from_str(input: &str) -> Result<Schedule, ScheduleError> {
        Schedule::parse(input)
    }
}

/// Writes the DrQ-v2 notation back; `Schedule::parse(&s.to_string())` gives `s` again.
impl fmt::Display for Schedule {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Schedule::Constant(value) => write!(f, "{value}"),
            Schedule::Linear { init, final_value, duration } => {
                write!(f, "linear({init},{final_value},{duration})")
            }
            Schedule::StepLinear { init, final1, duration1, final2, duration2 } => {
                write!(f, "step_linear({init},{final1},{duration1},{final2},{duration2})")
            }
        }
    }
}

/// Serialized as its string, so configs read like DrQ-v2's YAML.
impl serde::Serialize for Schedule {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

/// Accepts the string forms, and a bare number for a constant (`stddev_schedule = 0.2`).
impl<'de> serde::Deserialize<'de> for Schedule {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Schedule, D::Error> {
        struct ScheduleVisitor;

        impl serde::de::Visitor<'_> for ScheduleVisitor {
            type Value = Schedule;

            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a number or a schedule string such as \"linear(1.0,0.1,100000)\"")
            }

            fn visit_str<E: serde::de::Error>(self, value: &str) -> Result<Schedule, E> {
                Schedule::parse(value).map_err(E::custom)
            }

            fn visit_f64<E: serde::de::Error>(self, value: f64) -> Result<Schedule, E> {
                Schedule::parse(&value.to_string()).map_err(E::custom)
            }

            fn visit_i64<E: serde::de::Error>(self, value: i64) -> Result<Schedule, E> {
                Ok(Schedule::Constant(value as f64))
            }

            fn visit_u64<E: serde::de::Error>(self, value: u64) -> Result<Schedule, E> {
                Ok(Schedule::Constant(value as f64))
            }
        }

        deserializer.deserialize_any(ScheduleVisitor)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOLERANCE: f64 = 1e-12;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < TOLERANCE
    }

    #[test]
    fn constant_is_the_same_at_every_step() {
        let schedule = Schedule::parse("0.2").unwrap();
        assert_eq!(schedule, Schedule::Constant(0.2));
        for step in [0, 1, 1_000_000] {
            assert_eq!(schedule.value(step), 0.2);
        }
    }

    #[test]
    fn linear_at_start_middle_and_end() {
        let schedule = Schedule::parse("linear(1.0,0.1,100000)").unwrap();
        assert_eq!(schedule.value(0), 1.0);
        assert!(close(schedule.value(25_000), 0.775));
        assert!(close(schedule.value(50_000), 0.55));
        assert!(close(schedule.value(100_000), 0.1));
        assert!(close(schedule.value(1_000_000), 0.1));
    }

    #[test]
    fn step_linear_follows_both_ramps() {
        let schedule = Schedule::parse("step_linear(1.0, 0.5, 1000, 0.1, 2000)").unwrap();
        assert_eq!(schedule.value(0), 1.0);
        assert!(close(schedule.value(500), 0.75));
        // DrQ-v2 evaluates the first ramp up to and including duration1.
        assert!(close(schedule.value(1000), 0.5));
        assert!(close(schedule.value(2000), 0.3));
        assert!(close(schedule.value(3000), 0.1));
        assert!(close(schedule.value(10_000), 0.1));
    }

    #[test]
    fn whitespace_and_scientific_notation_are_accepted() {
        let schedule = Schedule::parse("  linear( 1 , 1e-1 , 1e5 ) ").unwrap();
        assert_eq!(schedule, Schedule::Linear { init: 1.0, final_value: 0.1, duration: 1e5 });
    }

    #[test]
    fn malformed_strings_are_errors_that_quote_the_input() {
        for (input, reason) in [
            ("", "empty"),
            ("fast", "`fast` is not a number"),
            ("linear(1.0,0.1)", "takes 3 arguments, got 2"),
            ("linear(1.0,0.1,100", "does not end with `)`"),
            ("linear(1.0,0.1,100)x", "does not end with `)`"),
            ("linear(1.0,abc,100)", "`abc` is not a number"),
            ("linear(1.0,0.1,0)", "duration must be > 0"),
            ("step_linear(1,0.5,10,0.1)", "takes 5 arguments, got 4"),
            ("step_linear(1,0.5,10,0.1,-5)", "duration2 must be > 0"),
            ("cosine(1,0,10)", "unknown schedule `cosine`"),
            ("inf", "not a finite number"),
        ] {
            let err = Schedule::parse(input).unwrap_err();
            let message = err.to_string();
            assert!(message.contains(&format!("`{input}`")), "{message}");
            assert!(message.contains(reason), "{input:?}: {message}");
        }
    }

    #[test]
    fn display_round_trips() {
        for input in ["0.2", "linear(1,0.1,100000)", "step_linear(1,0.5,1000,0.1,2000)", "1e-7"] {
            let schedule = Schedule::parse(input).unwrap();
            assert_eq!(Schedule::parse(&schedule.to_string()).unwrap(), schedule);
            if !input.contains('e') {
                assert_eq!(schedule.to_string(), input);
            }
        }
    }

    #[test]
    fn serde_accepts_strings_and_numbers() {
        #[derive(Debug, serde::Deserialize, serde::Serialize)]
        struct Holder {
            stddev_schedule: Schedule,
        }
        let holder: Holder = toml::from_str("stddev_schedule = 'linear(1.0,0.1,500)'").unwrap();
        assert_eq!(holder.stddev_schedule.value(500), 0.1);
        let holder: Holder = toml::from_str("stddev_schedule = 0.3").unwrap();
        assert_eq!(holder.stddev_schedule, Schedule::Constant(0.3));
        let holder: Holder = toml::from_str("stddev_schedule = 1").unwrap();
        assert_eq!(holder.stddev_schedule, Schedule::Constant(1.0));
        let text = toml::to_string(&holder).unwrap();
        assert_eq!(text.trim(), "stddev_schedule = \"1\"");
        let err = toml::from_str::<Holder>("stddev_schedule = 'linear(1,2)'").unwrap_err();
        assert!(err.to_string().contains("`linear(1,2)`"), "{err}");
    }
}
