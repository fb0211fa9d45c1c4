//! What an update reports: an ordered list of (name, value). DrQ-v2's own quantities keep their
//! names from `drqv2.py` so curves overlay the PyTorch ones; the additions are namespaced by the
//! component that produces them (`cde/`, `drnd/`, `pixel/`, `explore/`).

use serde::Serialize;

/// Metric names, in one place.
pub mod names {
    /// MSE(Q1, y) + MSE(Q2, y).
    pub const CRITIC_LOSS: &str = "critic_loss";
    /// Batch mean of Q1(obs, action).
    pub const CRITIC_Q1: &str = "critic_q1";
    /// Batch mean of Q2(obs, action).
    pub const CRITIC_Q2: &str = "critic_q2";
    /// Batch mean of the TD target y.
    pub const CRITIC_TARGET_Q: &str = "critic_target_q";
    /// -mean(min(Q1, Q2)) of the actor's sampled actions.
    pub const ACTOR_LOSS: &str = "actor_loss";
    /// Mean log-probability of the sampled actions (Normal, summed over dimensions).
    pub const ACTOR_LOGPROB: &str = "actor_logprob";
    /// Entropy of the Normal (summed over dimensions).
    pub const ACTOR_ENT: &str = "actor_ent";
    /// Fraction of the actor's mean action components tanh(mu) at the bound, |tanh(mu)| >= 0.99,
    /// over the batch: a policy whose mean sits at a corner of the action box (tanh saturated, so
    /// its gradient is ~0 there) reads 1.
    pub const ACTOR_MEAN_SATURATED: &str = "actor_mean_saturated";
    /// Batch mean of the actor's mean action |tanh(mu)|, over components.
    pub const ACTOR_MEAN_ABS: &str = "actor_mean_abs";
    /// Batch mean of the replay's n-step (extrinsic) reward.
    pub const BATCH_REWARD: &str = "batch_reward";
    /// The exploration std used in this update.
    pub const ACTOR_STDDEV: &str = "actor_stddev";
    /// Batch mean of the intrinsic part of the TD target's reward: the n-step sum of the rewards
    /// stored at collection time plus those computed on the batch (`intrinsic_timing = update`).
    pub const INTRINSIC_REWARD: &str = "explore/intrinsic_reward";
    /// Batch mean of L_recons (BCE of the predicted masks of obs).
    pub const CDE_RECONS_LOSS: &str = "cde/recons_loss";
    /// alpha * L_critic + beta * L_recons.
    pub const CDE_TOTAL_LOSS: &str = "cde/total_loss";
    /// Fraction of (sample, concept) pairs with p = 1 in obs.
    pub const CDE_VISIBLE_FRACTION: &str = "cde/visible_fraction";
}

/// An ordered list of (name, value) pairs.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Metrics(Vec<(String, f64)>);

impl Metrics {
    /// No metrics.
    pub fn new() -> Metrics {
        Metrics(Vec::new())
    }

    /// Appends one metric.
    pub fn push(&mut self, name: impl Into<String>, value: f64) {
        self.0.push((name.into(), value));
    }

    /// The value of `name`, if reported.
    pub fn get(&self, name: &str) -> Option<f64> {
        self.0.iter().find(|(n, _)| n == name).map(|(_, v)| *v)
    }

    /// The pairs in the order they were reported.
    pub fn iter(&self) -> impl Iterator<Item = (&str, f64)> {
        self.0.iter().map(|(n, v)| (n.as_str(), *v))
    }

    /// Number of metrics.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

impl IntoIterator for Metrics {
    type Item = (String, f64);
    type IntoIter = std::vec::IntoIter<(String, f64)>;

    fn into_iter(self) -> Self::IntoIter {
        self.0.into_iter()
    }
}
