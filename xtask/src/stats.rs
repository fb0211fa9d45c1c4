//! Interval estimates for results of a few seeds, after Agarwal et al. 2021, "Deep Reinforcement
//! Learning at the Edge of the Statistical Precipice" (NeurIPS), as its library rliable computes
//! them: the interquartile mean (IQM), percentile confidence intervals from a stratified
//! bootstrap, the probability of improvement P(X > Y) and performance profiles.
//!
//! Scores come grouped by task: `&[Vec<f64>]` holds one vector of per-run (per-seed) scores per
//! task, the strata. An aggregate pools the runs of every task, as rliable does on its runs x
//! tasks matrix; a bootstrap replicate draws each task's runs with replacement from that task's
//! own runs, so every replicate keeps every task and its number of runs. Tasks without runs are
//! ignored, and a statistic of no runs at all is NaN. Scores are finite (callers leave out runs
//! without a score).
//!
//! Every [`Bootstrap`] call starts a fresh ChaCha8 stream from its seed, so an interval depends
//! only on its inputs and the seed, never on what was computed before it.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Bootstrap replicates per interval unless told otherwise (rliable's examples use 2000 for
/// performance profiles; more only smooths the interval's ends).
pub const DEFAULT_REPS: usize = 2000;

/// Seed of the bootstrap stream unless told otherwise.
pub const DEFAULT_SEED: u64 = 0;

/// Coverage of the intervals unless told otherwise: 95 %, rliable's default.
pub const DEFAULT_CONFIDENCE: f64 = 0.95;

/// A point estimate and its confidence interval `[lo, hi]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Estimate {
    /// The statistic of the sample itself.
    pub point: f64,
    /// Lower end of the interval.
    pub lo: f64,
    /// Upper end of the interval.
    pub hi: f64,
}

impl Estimate {
    /// An estimate of nothing: NaN throughout.
    pub const NONE: Estimate = Estimate { point: f64::NAN, lo: f64::NAN, hi: f64::NAN };

    /// Whether `value` lies in `[lo, hi]`.
    pub fn contains(&self, value: f64) -> bool {
        self.lo <= value && value <= self.hi
    }
}

/// The arithmetic mean; NaN for no values.
pub fn mean(values: &[f64]) -> f64 {
    values.iter().sum::<f64>() / values.len() as f64
}

/// The interquartile mean: the mean of the sorted values after dropping `floor(n / 4)` from each
/// end, as `scipy.stats.trim_mean(values, 0.25)` (which rliable calls) cuts `int(0.25 * n)`. So
/// nothing is dropped for n < 4, and for n = 5 the middle three are averaged. NaN for no values.
pub fn iqm(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    iqm_of_sorted(&sorted)
}

fn iqm_of_sorted(sorted: &[f64]) -> f64 {
    let cut = sorted.len() / 4;
    mean(&sorted[cut..sorted.len() - cut])
}

/// The IQM of the runs of every task pooled (rliable's `aggregate_iqm` on a runs x tasks matrix).
pub fn aggregate_iqm(strata: &[Vec<f64>]) -> f64 {
    iqm(&strata.concat())
}

/// The mean over tasks of each task's mean over runs (rliable's `aggregate_mean`, and the
/// paper's "average" column). With the same number of runs in every task this is the mean of
/// all runs pooled; with unequal numbers each task still weighs the same.
pub fn aggregate_mean(strata: &[Vec<f64>]) -> f64 {
    let task_means: Vec<f64> = strata.iter().filter(|runs| !runs.is_empty()).map(|runs| mean(runs)).collect();
    mean(&task_means)
}

/// P(X > Y) on one task: the fraction of pairs (x_i, y_j) in which x wins, a tie counting half,
/// `(1 / nm) sum_i sum_j S(x_i, y_j)` (the Mann-Whitney U statistic over nm). NaN if either side
/// has no runs.
pub fn task_probability_of_improvement(x: &[f64], y: &[f64]) -> f64 {
    let wins: f64 = x
        .iter()
        .map(|a| {
            y.iter()
                .map(|b| match a.total_cmp(b) {
                    std::cmp::Ordering::Greater => 1.0,
                    std::cmp::Ordering::Equal => 0.5,
                    std::cmp::Ordering::Less => 0.0,
                })
                .sum::<f64>()
        })
        .sum();
    wins / (x.len() * y.len()) as f64
}

/// P(X > Y) averaged over tasks: `x[k]` and `y[k]` are the runs of X and Y on task k. Tasks where
/// either has no runs are left out. 0.5 means neither is better.
///
/// # Panics
///
/// If `x` and `y` hold different numbers of tasks.
pub fn probability_of_improvement(x: &[Vec<f64>], y: &[Vec<f64>]) -> f64 {
    assert_eq!(x.len(), y.len(), "X and Y must be scored on the same tasks");
    let per_task: Vec<f64> =
        x.iter().zip(y).filter(|(a, b)| !a.is_empty() && !b.is_empty()).map(|(a, b)| task_probability_of_improvement(a, b)).collect();
    mean(&per_task)
}

/// The run-score distribution at `tau`: the fraction of all runs, every task pooled, whose score
/// is above `tau` (rliable's `run_score_deviation`, a point of a performance profile).
pub fn fraction_above(strata: &[Vec<f64>], tau: f64) -> f64 {
    let (above, runs) = strata.iter().flatten().fold((0usize, 0usize), |(above, runs), &v| (above + usize::from(v > tau), runs + 1));
    above as f64 / runs as f64
}

/// `count` evenly spaced thresholds from 0 to 1, both included (`numpy.linspace(0, 1, count)`):
/// the tau axis of a performance profile of success rates.
///
/// # Panics
///
/// If `count` < 2.
pub fn thresholds(count: usize) -> Vec<f64> {
    assert!(count >= 2, "a profile needs at least the thresholds 0 and 1");
    (0..count).map(|i| i as f64 / (count - 1) as f64).collect()
}

/// The `q`-quantile (0 <= q <= 1) of sorted values by linear interpolation between order
/// statistics, numpy's default `percentile` method.
fn quantile_of_sorted(sorted: &[f64], q: f64) -> f64 {
    let h = (sorted.len() - 1) as f64 * q;
    let below = h.floor() as usize;
    let above = (below + 1).min(sorted.len() - 1);
    sorted[below] + (h - below as f64) * (sorted[above] - sorted[below])
}

/// The stratified bootstrap: how many replicates, from which seed, for which coverage.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bootstrap {
    /// Replicates per interval.
    pub reps: usize,
    /// Seed of the ChaCha8 stream each interval starts afresh.
    pub seed: u64,
    /// Coverage of the percentile interval, e.g. 0.95.
    pub confidence: f64,
}

impl Default for Bootstrap {
    fn default() -> Bootstrap {
        Bootstrap { reps: DEFAULT_REPS, seed: DEFAULT_SEED, confidence: DEFAULT_CONFIDENCE }
    }
}

impl Bootstrap {
    /// `statistic` of `strata` with its percentile interval: the `(1 - confidence) / 2` and
    /// `(1 + confidence) / 2` quantiles of the statistic over `reps` replicates, each task's runs
    /// drawn with replacement from that task alone. NaN throughout when there are no runs.
    pub fn interval(&self, strata: &[Vec<f64>], statistic: impl Fn(&[Vec<f64>]) -> f64) -> Estimate {
        self.intervals(&[strata], 1, |groups| vec![statistic(groups[0])]).pop().unwrap_or(Estimate::NONE)
    }

    /// [`aggregate_iqm`] with its interval.
    pub fn iqm(&self, strata: &[Vec<f64>]) -> Estimate {
        self.interval(strata, aggregate_iqm)
    }

    /// [`aggregate_mean`] with its interval.
    pub fn mean(&self, strata: &[Vec<f64>]) -> Estimate {
        self.interval(strata, aggregate_mean)
    }

    /// [`probability_of_improvement`] with its interval: X's runs and Y's runs are resampled
    /// independently, each within its task (rliable's `StratifiedIndependentBootstrap`).
    pub fn probability_of_improvement(&self, x: &[Vec<f64>], y: &[Vec<f64>]) -> Estimate {
        assert_eq!(x.len(), y.len(), "X and Y must be scored on the same tasks");
        self.intervals(&[x, y], 1, |groups| vec![probability_of_improvement(groups[0], groups[1])]).pop().unwrap_or(Estimate::NONE)
    }

    /// The performance profile at each of `taus` ([`fraction_above`]) with a pointwise interval;
    /// every threshold reads the same replicates, so the band is one bootstrap, as in rliable.
    pub fn performance_profile(&self, strata: &[Vec<f64>], taus: &[f64]) -> Vec<Estimate> {
        self.intervals(&[strata], taus.len(), |groups| taus.iter().map(|&tau| fraction_above(groups[0], tau)).collect())
    }

    /// The engine: `statistic` maps groups of strata (one group per algorithm) to `width`
    /// numbers; each replicate resamples every group's every task independently.
    fn intervals(&self, groups: &[&[Vec<f64>]], width: usize, statistic: impl Fn(&[&[Vec<f64>]]) -> Vec<f64>) -> Vec<Estimate> {
        assert!(self.reps > 0, "a bootstrap needs at least one replicate");
        assert!(self.confidence > 0.0 && self.confidence < 1.0, "confidence {} is not in (0, 1)", self.confidence);
        if groups.iter().all(|strata| strata.iter().all(Vec::is_empty)) {
            return vec![Estimate::NONE; width];
        }
        let points = statistic(groups);
        assert_eq!(points.len(), width, "the statistic returned {} numbers, not {width}", points.len());
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let mut resampled: Vec<Vec<Vec<f64>>> = groups.iter().map(|strata| strata.to_vec()).collect();
        let mut replicates: Vec<Vec<f64>> = vec![Vec::with_capacity(self.reps); width];
        for _ in 0..self.reps {
            for (strata, into) in groups.iter().zip(&mut resampled) {
                for (runs, drawn) in strata.iter().zip(into.iter_mut()) {
                    for slot in drawn.iter_mut() {
                        *slot = runs[rng.random_range(0..runs.len())];
                    }
                }
            }
            let views: Vec<&[Vec<f64>]> = resampled.iter().map(Vec::as_slice).collect();
            for (column, value) in replicates.iter_mut().zip(statistic(&views)) {
                column.push(value);
            }
        }
        let tail = (1.0 - self.confidence) / 2.0;
        points
            .into_iter()
            .zip(replicates)
            .map(|(point, mut column)| {
                column.sort_by(f64::total_cmp);
                Estimate { point, lo: quantile_of_sorted(&column, tail), hi: quantile_of_sorted(&column, 1.0 - tail) }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn iqm_cuts_a_quarter_of_n_rounded_down_from_each_end() {
        // n = 8: cut 2 from each end of 1..8, mean(3, 4, 5, 6) = 4.5.
        assert!(close(iqm(&[8.0, 1.0, 7.0, 2.0, 6.0, 3.0, 5.0, 4.0]), 4.5));
        // n = 5: int(1.25) = 1, sorted (1, 2, 3, 10, 100) -> mean(2, 3, 10) = 5.
        assert!(close(iqm(&[10.0, 1.0, 3.0, 2.0, 100.0]), 5.0));
        // n = 3: int(0.75) = 0, the plain mean: (0 + 0 + 0.9) / 3 = 0.3.
        assert!(close(iqm(&[0.0, 0.9, 0.0]), 0.3));
        // n = 7: int(1.75) = 1, sorted (0, .1, .2, .3, .4, .5, 5) -> mean(.1 .. .5) = 0.3.
        assert!(close(iqm(&[5.0, 0.0, 0.1, 0.2, 0.3, 0.4, 0.5]), 0.3));
        assert!(iqm(&[]).is_nan());
    }

    #[test]
    fn aggregates_pool_runs_but_weigh_tasks_alike_in_the_mean() {
        // Pooled (0, 1, 5, 5): cut 1 each end, mean(1, 5) = 3.
        assert!(close(aggregate_iqm(&[vec![0.0, 1.0], vec![5.0, 5.0]]), 3.0));
        // Task means 0.5 and 5: (0.5 + 5) / 2 = 2.75; an empty task is ignored.
        assert!(close(aggregate_mean(&[vec![0.0, 1.0], vec![5.0], vec![]]), 2.75));
    }

    #[test]
    fn probability_of_improvement_counts_wins_and_half_ties() {
        // Task 1, x = (1, 2), y = (1, 0): S(1,1) = .5, S(1,0) = 1, S(2,1) = 1, S(2,0) = 1 -> 3.5 / 4.
        // Task 2, x = (0), y = (1, 1, 0): 0 + 0 + .5 -> 0.5 / 3. Average: (0.875 + 1/6) / 2.
        let x = [vec![1.0, 2.0], vec![0.0]];
        let y = [vec![1.0, 0.0], vec![1.0, 1.0, 0.0]];
        assert!(close(probability_of_improvement(&x, &y), (0.875 + 1.0 / 6.0) / 2.0));
        // P(Y > X) = 1 - P(X > Y) pair by pair.
        assert!(close(probability_of_improvement(&y, &x), 1.0 - (0.875 + 1.0 / 6.0) / 2.0));
        // Identical samples: every win has its mirror loss, 0.5.
        assert!(close(probability_of_improvement(&x, &x), 0.5));
    }

    #[test]
    fn profile_counts_runs_strictly_above_tau() {
        // Runs (0, .2, .5, .5, 1): above 0: four of five; above .5: only 1.0; above 1: none.
        let strata = [vec![0.0, 0.2, 0.5], vec![0.5, 1.0]];
        let taus = thresholds(3);
        assert_eq!(taus, [0.0, 0.5, 1.0]);
        let profile: Vec<f64> = taus.iter().map(|&t| fraction_above(&strata, t)).collect();
        assert_eq!(profile, [0.8, 0.2, 0.0]);
    }

    #[test]
    fn quantiles_interpolate_linearly_as_numpy() {
        // h = (5 - 1) * 0.1 = 0.4: 1 + 0.4 * (2 - 1) = 1.4; q = 1 is the largest value.
        let sorted = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert!(close(quantile_of_sorted(&sorted, 0.1), 1.4));
        assert!(close(quantile_of_sorted(&sorted, 0.5), 3.0));
        assert!(close(quantile_of_sorted(&sorted, 1.0), 5.0));
    }

    #[test]
    fn bootstrap_resamples_within_each_task() {
        let bootstrap = Bootstrap::default();
        // One run: every replicate is that run.
        assert_eq!(bootstrap.iqm(&[vec![0.7]]), Estimate { point: 0.7, lo: 0.7, hi: 0.7 });
        // Runs (0, 1): a replicate's mean is 0 (p = 1/4), 0.5 (1/2) or 1 (1/4); with 2000
        // replicates both extremes hold far more than 2.5 % each, so the interval is [0, 1].
        assert_eq!(bootstrap.mean(&[vec![0.0, 1.0]]), Estimate { point: 0.5, lo: 0.0, hi: 1.0 });
        // Task 1 (0, 1), task 2 (5, 5). Replicates of task 1 are (0,0), (0,1) or (1,1), task 2
        // is always (5,5): pooled IQMs (0+5)/2 = 2.5 (p = 1/4), (1+5)/2 = 3 or 3, so [2.5, 3].
        // Pooling before resampling would also draw (5,5,5,5), with an upper end of 5.
        assert_eq!(bootstrap.iqm(&[vec![0.0, 1.0], vec![5.0, 5.0]]), Estimate { point: 3.0, lo: 2.5, hi: 3.0 });
        // Task means: task 1's replicate mean in {0, .5, 1}, task 2's 5: (m + 5) / 2 in [2.5, 3].
        assert_eq!(bootstrap.mean(&[vec![0.0, 1.0], vec![5.0]]), Estimate { point: 2.75, lo: 2.5, hi: 3.0 });
        assert!(bootstrap.iqm(&[vec![], vec![]]).point.is_nan());
    }

    #[test]
    fn bootstrap_is_reproducible_from_its_seed() {
        let strata = [vec![0.1, 0.5, 0.2, 0.9, 0.4], vec![0.3, 0.35, 0.8]];
        let a = Bootstrap::default().iqm(&strata);
        assert_eq!(a, Bootstrap::default().iqm(&strata));
        let other = Bootstrap { seed: 1, ..Bootstrap::default() }.iqm(&strata);
        assert_eq!(a.point, other.point);
        assert_ne!((a.lo, a.hi), (other.lo, other.hi));
        assert!(a.lo <= a.point && a.point <= a.hi, "{a:?}");
    }

    #[test]
    fn improvement_interval_resamples_both_sides() {
        // X always beats Y: every replicate is 1. Y never wins: 0.
        let x = [vec![0.8, 0.9], vec![0.7]];
        let y = [vec![0.1, 0.2], vec![0.0, 0.3]];
        let bootstrap = Bootstrap::default();
        assert_eq!(bootstrap.probability_of_improvement(&x, &y), Estimate { point: 1.0, lo: 1.0, hi: 1.0 });
        assert_eq!(bootstrap.probability_of_improvement(&y, &x), Estimate { point: 0.0, lo: 0.0, hi: 0.0 });
        // One task, x = (0, 1), y = (0.5): each x run beats y or not, P = 0.5; a replicate draws
        // x = (0,0) -> 0 (p = 1/4), (0,1) -> .5, (1,1) -> 1 (p = 1/4): the interval is [0, 1].
        let p = bootstrap.probability_of_improvement(&[vec![0.0, 1.0]], &[vec![0.5]]);
        assert_eq!(p, Estimate { point: 0.5, lo: 0.0, hi: 1.0 });
    }

    #[test]
    fn profile_band_holds_its_points() {
        let strata = [vec![0.0, 0.2, 0.5, 0.6, 0.9], vec![0.4, 0.5, 1.0]];
        let taus = thresholds(11);
        let band = Bootstrap::default().performance_profile(&strata, &taus);
        assert_eq!(band.len(), 11);
        for (estimate, tau) in band.iter().zip(&taus) {
            assert!(close(estimate.point, fraction_above(&strata, *tau)));
            assert!(estimate.lo <= estimate.point && estimate.point <= estimate.hi, "{tau}: {estimate:?}");
        }
        // Above 1 there is no run in any replicate.
        assert_eq!(band[10], Estimate { point: 0.0, lo: 0.0, hi: 0.0 });
    }

    /// A standard normal draw (Box-Muller), so the test needs no distribution crate.
    fn normal(rng: &mut ChaCha8Rng) -> f64 {
        let (u1, u2): (f64, f64) = (1.0 - rng.random::<f64>(), rng.random());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// The fraction of `trials` seeded experiments whose interval holds the true IQM. Each draws
    /// two tasks of 5 to 10 runs each, task A from N(0.4, 0.1), task B from N(0.8, 0.1): their
    /// even mixture is symmetric about 0.6, so the true pooled IQM is 0.6 and any trimmed mean of
    /// a sample with as many runs per task is unbiased for it.
    fn coverage(trials: u64, confidence: f64) -> f64 {
        const TRUE_IQM: f64 = 0.6;
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut covered = 0;
        for trial in 0..trials {
            let runs = rng.random_range(5..=10);
            let strata: Vec<Vec<f64>> =
                [0.4, 0.8].iter().map(|centre| (0..runs).map(|_| centre + 0.1 * normal(&mut rng)).collect()).collect();
            let bootstrap = Bootstrap { reps: DEFAULT_REPS, seed: trial, confidence };
            covered += usize::from(bootstrap.iqm(&strata).contains(TRUE_IQM));
        }
        covered as f64 / trials as f64
    }

    #[test]
    fn iqm_intervals_cover_the_true_iqm_at_about_the_nominal_rate() {
        // Percentile bootstrap intervals run a little narrow at 5 to 10 runs per task (this
        // seeded draw: 90 % of 500 trials). A bootstrap that pooled the tasks before resampling
        // would hold it in every trial; one that resampled nothing, in none.
        let rate = coverage(500, 0.95);
        assert!((0.85..=0.99).contains(&rate), "95 % intervals held the true IQM in {:.1} % of trials", rate * 100.0);
        // The same check tells widths apart: 50 % intervals hold it about half the time (45 %).
        let rate = coverage(500, 0.5);
        assert!((0.3..=0.65).contains(&rate), "50 % intervals held the true IQM in {:.1} % of trials", rate * 100.0);
    }
}
