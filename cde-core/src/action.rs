//! `Action`: what a policy sends to an env, checked before it can reach the physics.

use crate::error::{Error, Result};

/// A continuous action; for the CDE tasks `(dx, dy, dz, gripper)` in `[-1, 1]^4`.
///
/// Values outside `[-1, 1]` are legal (envs clip them, as robosuite does); non-finite values and
/// a wrong length are not, and [`Action::validate`] says which component is at fault.
#[derive(Clone, Debug, PartialEq)]
pub struct Action(Vec<f32>);

impl Action {
    /// Wraps the components; call [`Action::validate`] (envs do) before using them.
    pub fn new(values: Vec<f32>) -> Action {
        Action(values)
    }

    /// The components.
    pub fn as_slice(&self) -> &[f32] {
        &self.0
    }

    /// Number of components.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// True for a zero-length action (never valid for an env).
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Checks the length and that every component is finite.
    pub fn validate(&self, expected_dim: usize) -> Result<()> {
        if self.0.len() != expected_dim {
            return Err(Error::ActionLength { expected: expected_dim, got: self.0.len() });
        }
        match self.0.iter().position(|v| !v.is_finite()) {
            Some(index) => Err(Error::NonFiniteAction { index, value: self.0[index] }),
            None => Ok(()),
        }
    }
}

impl From<Vec<f32>> for Action {
    fn from(values: Vec<f32>) -> Self {
        Action(values)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrong_length_names_both_lengths() {
        let err = Action::new(vec![0.0; 3]).validate(4).unwrap_err();
        assert!(matches!(err, Error::ActionLength { expected: 4, got: 3 }));
        assert!(err.to_string().contains("has 3 components but the env expects 4"));
    }

    #[test]
    fn nan_names_the_index_and_value() {
        let err = Action::new(vec![0.0, 0.5, f32::NAN, 1.0]).validate(4).unwrap_err();
        assert!(matches!(err, Error::NonFiniteAction { index: 2, .. }));
        assert!(err.to_string().contains("component 2 is NaN"), "{err}");
        let err = Action::new(vec![f32::INFINITY, 0.0, 0.0, 0.0]).validate(4).unwrap_err();
        assert!(err.to_string().contains("component 0 is inf"), "{err}");
    }

    #[test]
    fn finite_actions_pass_even_outside_the_unit_box() {
        Action::new(vec![-3.0, 0.0, 1.0, 2.0]).validate(4).unwrap();
    }
}
