//! The one RANSAC driver: generic over the estimator, the sampler and the scoring.
//!
//! The loop (Fischler & Bolles 1981, with the MSAC score of Torr & Zisserman 2000 and the local optimisation
//! of Chum, Matas & Kittler 2003, "Locally optimized RANSAC"):
//!
//! 1. draw a minimal sample with the [`Sampler`];
//! 2. solve it with [`Estimator::solve_minimal`] into a candidate vector owned by the driver (allocated once);
//! 3. score every candidate with the [`Scoring`] over all data (a partial sum that already exceeds the best
//!    score stops early: the score is a sum of non-negative costs);
//! 4. on a new best model, the local optimisation re-fits it on its inliers ([`Estimator::fit_nonminimal`],
//!    repeated while the score improves);
//! 5. stop after `k = log(1 - p) / log(1 - w^s)` trials (confidence `p`, best inlier ratio `w`, sample size
//!    `s`), clamped to `[min_trials, max_trials]`;
//! 6. refine the final model non-linearly ([`Estimator::refine_final`]: Levenberg-Marquardt with analytic
//!    Jacobians, under a Cauchy loss scaled by the threshold for F and E, least squares for H and the
//!    absolute pose) on the matches within [`Estimator::final_fit_factor`] times the threshold (its
//!    inliers; twice the threshold for H), kept unless it raises the MSAC score by more than 1 %; for H, where
//!    the refined model's set differs from the one it was fitted on, refine once more on the new set. At the
//!    end only: the refinement is the expensive part of the local optimisation and only the final model
//!    needs it (the re-fits already steer the search).
//!
//! Everything random comes from the sampler's generator, seeded by [`RansacOptions::seed`]: the same input
//! and seed give the same report.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::GeometryError;

/// A model that RANSAC can estimate: a minimal solver, residuals and (optionally) a non-minimal fit.
///
/// Residuals are *squared* and in the unit of [`RansacOptions::max_error_px`] squared (px²), so that one
/// threshold means the same thing for every estimator.
pub trait Estimator {
    type Model: Clone;
    /// The number of data a minimal sample holds.
    fn sample_size(&self) -> usize;
    /// The number of data.
    fn num_data(&self) -> usize;
    /// Solves the minimal sample (indices into the data, `sample_size()` of them, distinct) and *appends*
    /// 0..N candidates to `models`, which the driver has cleared. A degenerate sample appends nothing.
    /// Must not allocate beyond the growth of `models` (the driver reserves its capacity once).
    fn solve_minimal(&self, sample: &[usize], models: &mut Vec<Self::Model>);
    /// The squared residual of datum `index` under `model`, in px². Non-finite residuals count as outliers.
    fn residual_sq(&self, model: &Self::Model, index: usize) -> f64;
    /// A least-squares fit on more than a minimal sample (the local optimisation's re-fit), starting from
    /// `model` where the method needs a start. `None` when the fit is degenerate or not provided.
    fn fit_nonminimal(&self, _inliers: &[usize], _model: &Self::Model) -> Option<Self::Model> {
        None
    }
    /// A non-linear refinement on the inliers (minimising the residual itself). `None` when not provided.
    fn refine(&self, _inliers: &[usize], _model: &Self::Model) -> Option<Self::Model> {
        None
    }
    /// The refinement of the final model on its inliers at the run's threshold `max_error_px`: by default
    /// [`Estimator::refine`]; the F and E estimators of this crate minimise a robust loss there ([`final_loss`]).
    fn refine_final(
        &self,
        inliers: &[usize],
        model: &Self::Model,
        _max_error_px: f64,
    ) -> Option<Self::Model> {
        self.refine(inliers, model)
    }
    /// The final refinement fits the matches within this factor (at least 1) times the threshold of the
    /// model: 1 by default (its inliers); the homography estimator widens it.
    fn final_fit_factor(&self) -> f64 {
        1.0
    }
}

/// The robust loss of the final refinement of F and E at threshold `max_error_px`: Cauchy with half the
/// threshold as its scale (as PoseLib's default refinement after its RANSAC), so that the inliers near the
/// threshold, where the outliers that happen to fall inside it concentrate, weigh less than in a
/// least-squares fit.
pub fn final_loss(max_error_px: f64) -> crate::Loss {
    crate::Loss::Cauchy {
        scale_px: 0.5 * max_error_px,
    }
}

/// How much the final refinement may raise the MSAC score (relatively) and still be kept: a robust loss
/// trades a little of the truncated squared error for less weight on the residuals near the threshold (the
/// observed trade is below 0.1 %); a larger rise would mean the refinement left the model's basin.
const FINAL_REFINE_SLACK: f64 = 0.01;

/// At most this many final refinements on a set wider than the inliers (`Estimator::final_fit_factor` above
/// 1): the first on the set of the best model, each further one on that of the previous refinement where it
/// changed. On the inliers themselves, one refinement.
const FINAL_REFINE_ROUNDS: usize = 2;

/// Draws minimal samples: `out.len()` distinct indices in `0..num_data`.
pub trait Sampler {
    fn sample(&mut self, num_data: usize, out: &mut [usize]);
}

/// Uniform sampling without replacement from a seeded ChaCha8 generator.
#[derive(Clone, Debug)]
pub struct UniformSampler {
    rng: ChaCha8Rng,
}

impl UniformSampler {
    pub fn new(seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }
}

impl Sampler for UniformSampler {
    fn sample(&mut self, num_data: usize, out: &mut [usize]) {
        debug_assert!(out.len() <= num_data);
        // Rejection of repeats: samples are tiny (3..8) against hundreds of data, so a repeat is rare and
        // this beats a shuffle of the whole index set.
        let mut filled = 0;
        while filled < out.len() {
            let candidate = self.rng.random_range(0..num_data);
            if !out[..filled].contains(&candidate) {
                out[filled] = candidate;
                filled += 1;
            }
        }
    }
}

/// The cost of one residual; a model's score is the sum over the data, lower is better.
pub trait Scoring {
    fn cost(&self, residual_sq: f64, threshold_sq: f64) -> f64;
}

/// MSAC (Torr & Zisserman 2000): an inlier costs its squared residual, an outlier the squared threshold.
/// Prefers, among models with the same support, the one that fits its inliers best.
#[derive(Clone, Copy, Debug, Default)]
pub struct Msac;

impl Scoring for Msac {
    #[inline]
    fn cost(&self, residual_sq: f64, threshold_sq: f64) -> f64 {
        // `!(a <= b)` so that a NaN residual costs as an outlier.
        if residual_sq <= threshold_sq {
            residual_sq
        } else {
            threshold_sq
        }
    }
}

/// Classic RANSAC: an outlier costs 1, an inlier nothing (the score counts the outliers).
#[derive(Clone, Copy, Debug, Default)]
pub struct InlierCount;

impl Scoring for InlierCount {
    #[inline]
    fn cost(&self, residual_sq: f64, threshold_sq: f64) -> f64 {
        if residual_sq <= threshold_sq {
            0.0
        } else {
            1.0
        }
    }
}

/// The options of a RANSAC run. Defaults: 4 px, confidence 0.9999, 0..10 000 trials (as COLMAP: the adaptive
/// bound alone decides, so clean data stop after a few trials), local optimisation on with up to 10 re-fits,
/// seed 0.
#[derive(Clone, Debug, PartialEq)]
pub struct RansacOptions {
    /// A datum is an inlier when its residual is at most this, in pixels (the estimator's residual unit).
    pub max_error_px: f64,
    /// The probability `p` that at least one sample was outlier-free when the run stops, in (0, 1).
    pub confidence: f64,
    /// At least this many trials (the adaptive bound may ask for fewer on clean data).
    pub min_trials: usize,
    /// At most this many trials, at least `min_trials`.
    pub max_trials: usize,
    /// A model with fewer inliers than this fraction of the data is reported as no model, in [0, 1].
    pub min_inlier_ratio: f64,
    /// Whether each new best model is locally optimised (re-fit on its inliers, then refined).
    pub local_optimization: bool,
    /// The most re-fits of one local optimisation (it stops earlier when the score stops improving).
    pub lo_max_iterations: usize,
    /// The seed of the sampler's generator.
    pub seed: u64,
}

impl Default for RansacOptions {
    fn default() -> Self {
        Self {
            max_error_px: 4.0,
            confidence: 0.9999,
            min_trials: 0,
            max_trials: 10_000,
            min_inlier_ratio: 0.0,
            local_optimization: true,
            lo_max_iterations: 10,
            seed: 0,
        }
    }
}

impl RansacOptions {
    /// Checks every field; [`GeometryError::InvalidOption`] names the first one out of range.
    pub fn validate(&self) -> Result<(), GeometryError> {
        let invalid = |field, value: String, reason| GeometryError::InvalidOption {
            field,
            value,
            reason,
        };
        if !(self.max_error_px.is_finite() && self.max_error_px > 0.0) {
            return Err(invalid(
                "max_error_px",
                self.max_error_px.to_string(),
                "must be finite and positive",
            ));
        }
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            return Err(invalid(
                "confidence",
                self.confidence.to_string(),
                "must be in (0, 1)",
            ));
        }
        if self.max_trials == 0 {
            return Err(invalid("max_trials", "0".into(), "must be at least 1"));
        }
        if self.min_trials > self.max_trials {
            return Err(invalid(
                "min_trials",
                self.min_trials.to_string(),
                "must be at most max_trials",
            ));
        }
        if !(0.0..=1.0).contains(&self.min_inlier_ratio) {
            return Err(invalid(
                "min_inlier_ratio",
                self.min_inlier_ratio.to_string(),
                "must be in [0, 1]",
            ));
        }
        Ok(())
    }
}

/// What a RANSAC run found. `model` is `None` when no sample gave a model with enough inliers.
#[derive(Clone, Debug, PartialEq)]
pub struct RansacReport<M> {
    pub model: Option<M>,
    /// One flag per datum: whether its residual under `model` is within the threshold (all false without a
    /// model).
    pub inlier_mask: Vec<bool>,
    /// The number of inliers (the support).
    pub num_inliers: usize,
    /// The model's score (sum of costs, lower is better); infinite without a model.
    pub score: f64,
    /// The number of minimal samples drawn.
    pub num_trials: usize,
    /// How many local optimisations improved the best model.
    pub num_lo_improvements: usize,
}

impl<M> RansacReport<M> {
    /// The inlier ratio (0 without data).
    pub fn inlier_ratio(&self) -> f64 {
        if self.inlier_mask.is_empty() {
            0.0
        } else {
            self.num_inliers as f64 / self.inlier_mask.len() as f64
        }
    }

    /// The indices of the inliers.
    pub fn inlier_indices(&self) -> Vec<usize> {
        self.inlier_mask
            .iter()
            .enumerate()
            .filter_map(|(i, &b)| b.then_some(i))
            .collect()
    }
}

/// The number of trials after which an outlier-free sample has been drawn with probability `confidence`,
/// when a fraction `inlier_ratio` of the data are inliers and a sample holds `sample_size` data.
pub fn required_trials(inlier_ratio: f64, sample_size: usize, confidence: f64) -> usize {
    let all_inliers = inlier_ratio.clamp(0.0, 1.0).powi(sample_size as i32);
    if all_inliers <= f64::EPSILON {
        return usize::MAX;
    }
    if all_inliers >= 1.0 - f64::EPSILON {
        return 1;
    }
    let k = (1.0 - confidence).ln() / (1.0 - all_inliers).ln();
    if k.is_finite() && k < usize::MAX as f64 {
        k.ceil() as usize
    } else {
        usize::MAX
    }
}

/// A RANSAC driver with its options (validated here), sampler and scoring.
#[derive(Clone, Debug)]
pub struct Ransac<S = UniformSampler, C = Msac> {
    options: RansacOptions,
    sampler: S,
    scoring: C,
}

impl Ransac<UniformSampler, Msac> {
    /// MSAC with uniform sampling seeded by `options.seed`.
    pub fn msac(options: RansacOptions) -> Result<Self, GeometryError> {
        let seed = options.seed;
        Self::new(options, UniformSampler::new(seed), Msac)
    }
}

impl<S: Sampler, C: Scoring> Ransac<S, C> {
    pub fn new(options: RansacOptions, sampler: S, scoring: C) -> Result<Self, GeometryError> {
        options.validate()?;
        Ok(Self {
            options,
            sampler,
            scoring,
        })
    }

    pub fn options(&self) -> &RansacOptions {
        &self.options
    }

    /// The score of `model` over all data, stopping once it exceeds `bound` (then the returned value is
    /// only known to exceed it).
    fn score<E: Estimator>(&self, estimator: &E, model: &E::Model, bound: f64) -> f64 {
        let threshold_sq = self.options.max_error_px * self.options.max_error_px;
        let mut score = 0.0;
        for i in 0..estimator.num_data() {
            score += self
                .scoring
                .cost(estimator.residual_sq(model, i), threshold_sq);
            if score > bound {
                return score;
            }
        }
        score
    }

    /// The score of `model` over all data and its inliers (written to `inliers`), stopping once the score
    /// exceeds `bound` (then the returned value is only known to exceed it and `inliers` is partial). One
    /// pass over the data: the sum of the costs and the inlier indices of the same residuals.
    fn score_collect<E: Estimator>(
        &self,
        estimator: &E,
        model: &E::Model,
        bound: f64,
        inliers: &mut Vec<usize>,
    ) -> f64 {
        let threshold_sq = self.options.max_error_px * self.options.max_error_px;
        inliers.clear();
        let mut score = 0.0;
        for i in 0..estimator.num_data() {
            let r = estimator.residual_sq(model, i);
            score += self.scoring.cost(r, threshold_sq);
            if r <= threshold_sq {
                inliers.push(i);
            }
            if score > bound {
                return score;
            }
        }
        score
    }

    /// Runs RANSAC on `estimator`'s data.
    pub fn estimate<E: Estimator>(&mut self, estimator: &E) -> RansacReport<E::Model> {
        let n = estimator.num_data();
        let s = estimator.sample_size();
        let mut report = RansacReport {
            model: None,
            inlier_mask: vec![false; n],
            num_inliers: 0,
            score: f64::INFINITY,
            num_trials: 0,
            num_lo_improvements: 0,
        };
        if s == 0 || n < s {
            return report;
        }
        let opts = self.options.clone();
        let mut sample = vec![0usize; s];
        // Minimal solvers give at most 10 candidates (the 5-point); reserve once, reuse every trial.
        let mut candidates: Vec<E::Model> = Vec::with_capacity(16);
        // Invariant: `inliers` holds the inliers of `best`; `scratch` those of the model being scored.
        let mut inliers: Vec<usize> = Vec::with_capacity(n);
        let mut scratch: Vec<usize> = Vec::with_capacity(n);
        let mut best: Option<E::Model> = None;
        let mut best_score = f64::INFINITY;
        let mut max_trials = opts.max_trials;
        let mut trial = 0;
        while trial < max_trials {
            trial += 1;
            self.sampler.sample(n, &mut sample);
            candidates.clear();
            estimator.solve_minimal(&sample, &mut candidates);
            let mut improved = false;
            for model in candidates.drain(..) {
                // Most candidates lose, most of them early: the score alone, without the inlier indices.
                let score = self.score(estimator, &model, best_score);
                if score < best_score {
                    best_score = score;
                    best = Some(model);
                    improved = true;
                }
            }
            if !improved {
                continue;
            }
            if let Some(model) = &best {
                self.score_collect(estimator, model, f64::INFINITY, &mut inliers);
            }
            if opts.local_optimization
                && let Some(model) = best.take()
            {
                let (model, score, gained) = self.local_optimization(
                    estimator,
                    model,
                    best_score,
                    &mut inliers,
                    &mut scratch,
                );
                best_score = score;
                report.num_lo_improvements += usize::from(gained);
                best = Some(model);
            }
            let needed = required_trials(inliers.len() as f64 / n as f64, s, opts.confidence);
            max_trials = needed.max(opts.min_trials).min(opts.max_trials);
        }
        report.num_trials = trial;
        if opts.local_optimization {
            self.refine_final(
                estimator,
                &mut best,
                &mut best_score,
                &mut inliers,
                &mut scratch,
                &mut report,
            );
        }
        if let Some(model) = best {
            let enough =
                inliers.len() >= s && inliers.len() as f64 >= opts.min_inlier_ratio * n as f64;
            if enough {
                for &i in &inliers {
                    report.inlier_mask[i] = true;
                }
                report.num_inliers = inliers.len();
                report.score = best_score;
                report.model = Some(model);
            }
        }
        report
    }

    /// The final refinement ([`Estimator::refine_final`]) of `best` on the matches within
    /// [`Estimator::final_fit_factor`] times the threshold, repeated from the refined model while that set
    /// changes where it is wider than the inliers (at most [`FINAL_REFINE_ROUNDS`] refinements); each refined model is kept unless it raises the
    /// MSAC score of the model before the first by more than [`FINAL_REFINE_SLACK`]. `inliers` holds the
    /// inliers of `best` on entry and on return.
    fn refine_final<E: Estimator>(
        &self,
        estimator: &E,
        best: &mut Option<E::Model>,
        best_score: &mut f64,
        inliers: &mut Vec<usize>,
        scratch: &mut Vec<usize>,
        report: &mut RansacReport<E::Model>,
    ) {
        let s = estimator.sample_size();
        let threshold = self.options.max_error_px;
        let factor = estimator.final_fit_factor().max(1.0);
        let fit_sq = (factor * threshold) * (factor * threshold);
        // The matches the refinement fits: the inliers, or those within the wider bound.
        let collect = |model: &E::Model, inliers: &[usize], out: &mut Vec<usize>| {
            out.clear();
            if factor > 1.0 {
                out.extend(
                    (0..estimator.num_data())
                        .filter(|&i| estimator.residual_sq(model, i) <= fit_sq),
                );
            } else {
                out.extend_from_slice(inliers);
            }
        };
        let Some(model) = best.as_ref() else { return };
        let mut fit_set = Vec::with_capacity(estimator.num_data());
        collect(model, inliers, &mut fit_set);
        let bound = *best_score * (1.0 + FINAL_REFINE_SLACK);
        // Only a set wider than the inliers is refined again: for the inliers themselves (F, E, PnP) a second
        // refinement on the re-collected set gained nothing on the benchmark's 50 problems per cell beyond
        // noise.
        let rounds = if factor > 1.0 { FINAL_REFINE_ROUNDS } else { 1 };
        for _ in 0..rounds {
            let Some(model) = best.as_ref() else { return };
            if fit_set.len() <= s {
                return;
            }
            let Some(refined) = estimator.refine_final(&fit_set, model, threshold) else {
                return;
            };
            let refined_score = self.score_collect(estimator, &refined, bound, scratch);
            if refined_score > bound {
                return;
            }
            *best_score = refined_score;
            std::mem::swap(inliers, scratch);
            report.num_lo_improvements += 1;
            // `scratch` (the previous inliers) now takes the refined model's fit set.
            collect(&refined, inliers, scratch);
            *best = Some(refined);
            if *scratch == fit_set {
                return;
            }
            std::mem::swap(&mut fit_set, scratch);
        }
    }

    /// LO step: re-fit on the inliers while the score improves. `inliers` holds the inliers of `model` on
    /// entry and those of the returned model on return. Returns the best of the models seen, its score and
    /// whether the step improved on `model`.
    fn local_optimization<E: Estimator>(
        &self,
        estimator: &E,
        model: E::Model,
        score: f64,
        inliers: &mut Vec<usize>,
        scratch: &mut Vec<usize>,
    ) -> (E::Model, f64, bool) {
        let s = estimator.sample_size();
        let mut best = model;
        let mut best_score = score;
        let mut gained = false;
        for _ in 0..self.options.lo_max_iterations {
            // A non-minimal fit needs more data than the minimal sample to be over-determined.
            if inliers.len() <= s {
                break;
            }
            let Some(refit) = estimator.fit_nonminimal(inliers, &best) else {
                break;
            };
            let refit_score = self.score_collect(estimator, &refit, best_score, scratch);
            if refit_score >= best_score {
                break;
            }
            // Any growth counts: stopping at a growth under 1 % saved a re-fit or two but lost 12 % of
            // the inliers of one Unity Hall pair (the re-fits walk out of a poor basin a few at a time).
            let grew = scratch.len() > inliers.len();
            best = refit;
            best_score = refit_score;
            gained = true;
            std::mem::swap(inliers, scratch);
            // Another re-fit on the same inlier set would only polish the fit, which the final
            // refinement does once; it pays only when the inlier set grew.
            if !grew {
                break;
            }
        }
        (best, best_score, gained)
    }
}
