//! Settings of the regression core: `[training]` and `[regression.*]` in the config.

use serde::{Deserialize, Serialize};

use crate::check::{AutoOr, Check};
use crate::error::Result;

/// How the labelled dataset is split into training and validation parts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum SplitKind {
    /// Random rows (the paper's protocol). Leaks neighbouring video frames into validation.
    Random,
    /// Contiguous time blocks: every third block is held out.
    Blocked,
}

/// `[training]`: validation protocol and σ calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainingSettings {
    /// Split used by `train` and `eval --compare` unless `--split` is given.
    pub split: SplitKind,
    /// Share of rows held out for validation (the paper: 1/3).
    pub validation_fraction: f64,
    /// Number of contiguous time blocks for the blocked split.
    pub blocks: usize,
    /// Seconds dropped from training on each side of a validation block (blocked split),
    /// so that frames next to a held-out frame do not leak into training.
    pub guard_s: f64,
    /// Seed of the random split and of randomised regressors.
    pub seed: u64,
    /// Share of the training rows set aside inside `fit` to calibrate σ.
    pub calibration_fraction: f64,
    /// Target share of held-out errors within ±1.96σ.
    pub sigma_coverage: f64,
}

impl Default for TrainingSettings {
    fn default() -> Self {
        TrainingSettings {
            split: SplitKind::Random,
            validation_fraction: 1.0 / 3.0,
            blocks: 9,
            guard_s: 1.0,
            seed: 1,
            calibration_fraction: 0.2,
            sigma_coverage: 0.95,
        }
    }
}

impl TrainingSettings {
    pub(crate) fn validate(&self, c: &Check) -> Result<()> {
        c.range(
            "training.validation_fraction",
            self.validation_fraction,
            0.01,
            0.9,
        )?;
        if self.blocks < 3 {
            return Err(c.fail("training.blocks", "must be at least 3"));
        }
        c.range("training.guard_s", self.guard_s, 0.0, 3600.0)?;
        c.range(
            "training.calibration_fraction",
            self.calibration_fraction,
            0.05,
            0.5,
        )?;
        c.range("training.sigma_coverage", self.sigma_coverage, 0.5, 0.999)
    }
}

/// `[regression]`: one table per regressor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct RegressionSettings {
    pub lsboost: LsBoostSettings,
    pub kernel: KernelSettings,
    pub svr: SvrSettings,
    pub best: BestSettings,
}

impl RegressionSettings {
    pub(crate) fn validate(&self, c: &Check) -> Result<()> {
        self.lsboost.validate(c)?;
        self.kernel.validate(c)?;
        self.svr.validate(c)?;
        self.best.validate(c)
    }
}

/// `[regression.lsboost]`: MATLAB `fitrensemble(..., 'Method', 'LSBoost')` defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LsBoostSettings {
    /// Boosting cycles (trees per axis).
    pub trees: usize,
    /// Shrinkage applied to each tree.
    pub learning_rate: f64,
    /// Maximum number of splits (branch nodes) per tree.
    pub max_splits: usize,
    /// Minimum samples in a leaf.
    pub min_leaf: usize,
    /// Minimum samples in a node for it to be split.
    pub min_parent: usize,
    /// Histogram bins per feature for split search (more = closer to exact CART).
    pub max_bins: usize,
    /// How each tree spends its split budget.
    pub growth: super::gbdt::Growth,
}

impl Default for LsBoostSettings {
    fn default() -> Self {
        LsBoostSettings {
            trees: 100,
            learning_rate: 1.0,
            max_splits: 10,
            min_leaf: 1,
            min_parent: 10,
            max_bins: 4096,
            growth: super::gbdt::Growth::BestFirst,
        }
    }
}

impl LsBoostSettings {
    fn validate(&self, c: &Check) -> Result<()> {
        c.at_least_one("regression.lsboost.trees", self.trees)?;
        c.range(
            "regression.lsboost.learning_rate",
            self.learning_rate,
            1e-4,
            1.0,
        )?;
        c.at_least_one("regression.lsboost.max_splits", self.max_splits)?;
        c.at_least_one("regression.lsboost.min_leaf", self.min_leaf)?;
        c.at_least_one("regression.lsboost.min_parent", self.min_parent)?;
        c.range(
            "regression.lsboost.max_bins",
            self.max_bins as f64,
            2.0,
            65535.0,
        )
    }
}

/// `[regression.kernel]`: MATLAB `fitrkernel(..., 'Learner', 'leastsquares')`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KernelSettings {
    /// Random feature dimensions; auto = 2^ceil(min(log2(p) + 5, 15)) as MATLAB does.
    pub expansion_dims: AutoOr<usize>,
    /// Standardise predictors before the expansion (MATLAB's default: no).
    pub standardize: bool,
    /// Kernel scale (length scale in predictor units); MATLAB's default is 1; auto = median
    /// pairwise distance on a subsample, in the spirit of MATLAB's heuristic.
    pub kernel_scale: AutoOr<f64>,
    /// Ridge regularisation; auto = 1/n as MATLAB does.
    pub lambda: AutoOr<f64>,
}

impl Default for KernelSettings {
    fn default() -> Self {
        KernelSettings {
            expansion_dims: AutoOr::Auto,
            standardize: false,
            kernel_scale: AutoOr::Value(1.0),
            lambda: AutoOr::Auto,
        }
    }
}

impl KernelSettings {
    fn validate(&self, c: &Check) -> Result<()> {
        if let AutoOr::Value(d) = self.expansion_dims {
            c.range("regression.kernel.expansion_dims", d as f64, 1.0, 32768.0)?;
        }
        if let AutoOr::Value(s) = self.kernel_scale {
            c.positive("regression.kernel.kernel_scale", s)?;
        }
        if let AutoOr::Value(l) = self.lambda {
            c.positive("regression.kernel.lambda", l)?;
        }
        Ok(())
    }
}

/// `[regression.svr]`: MATLAB `fitrsvm` defaults (linear kernel).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SvrSettings {
    /// Half-width of the insensitive tube (m); auto = iqr(y)/13.49 as MATLAB does.
    pub epsilon: AutoOr<f64>,
    /// Box constraint C; auto = iqr(y)/1.349 as MATLAB does.
    pub box_constraint: AutoOr<f64>,
    /// Passes of dual coordinate descent over the data.
    pub max_passes: usize,
}

impl Default for SvrSettings {
    fn default() -> Self {
        SvrSettings {
            epsilon: AutoOr::Auto,
            box_constraint: AutoOr::Auto,
            max_passes: 200,
        }
    }
}

impl SvrSettings {
    fn validate(&self, c: &Check) -> Result<()> {
        if let AutoOr::Value(e) = self.epsilon {
            c.range("regression.svr.epsilon", e, 0.0, 1e6)?;
        }
        if let AutoOr::Value(b) = self.box_constraint {
            c.positive("regression.svr.box_constraint", b)?;
        }
        c.at_least_one("regression.svr.max_passes", self.max_passes)
    }
}

/// `[regression.best]`: self-calibrated camera + range cues + flight-volume prior + boosted
/// residual correction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BestSettings {
    /// Use the blob's bounding-box width and height as extra range cues when the data has them.
    pub use_bbox: bool,
    /// Weight range along the viewing ray by a soft prior on the training flight volume.
    pub volume_prior: bool,
    /// Soft edge of that prior beyond the training volume, as a share of its extent per axis.
    pub prior_margin: f64,
    /// Share of positions the prior expects outside the training volume (its robust part).
    pub prior_outside_share: f64,
    /// Boosted trees per axis in the residual correction (0 disables it).
    pub residual_trees: usize,
    /// Shrinkage of the residual trees.
    pub residual_learning_rate: f64,
    /// Maximum leaves per residual tree.
    pub residual_max_leaves: usize,
    /// Minimum samples per leaf of a residual tree.
    pub residual_min_leaf: usize,
    /// Keep the residual correction only if it lowers the held-out MAD by this share on average.
    pub residual_min_gain: f64,
    /// ... and by at least this many metres on average (a relative gain on millimetre errors
    /// is not worth the trees).
    pub residual_min_gain_m: f64,
}

impl Default for BestSettings {
    fn default() -> Self {
        BestSettings {
            use_bbox: true,
            volume_prior: true,
            prior_margin: 0.01,
            prior_outside_share: 0.05,
            residual_trees: 100,
            residual_learning_rate: 0.2,
            residual_max_leaves: 15,
            residual_min_leaf: 40,
            residual_min_gain: 0.02,
            residual_min_gain_m: 0.005,
        }
    }
}

impl BestSettings {
    fn validate(&self, c: &Check) -> Result<()> {
        c.range("regression.best.prior_margin", self.prior_margin, 0.0, 10.0)?;
        c.range(
            "regression.best.prior_outside_share",
            self.prior_outside_share,
            1e-6,
            0.5,
        )?;
        c.range(
            "regression.best.residual_learning_rate",
            self.residual_learning_rate,
            1e-4,
            1.0,
        )?;
        if self.residual_max_leaves < 2 {
            return Err(c.fail("regression.best.residual_max_leaves", "must be at least 2"));
        }
        c.at_least_one("regression.best.residual_min_leaf", self.residual_min_leaf)?;
        c.range(
            "regression.best.residual_min_gain",
            self.residual_min_gain,
            -1.0,
            1.0,
        )?;
        c.range(
            "regression.best.residual_min_gain_m",
            self.residual_min_gain_m,
            0.0,
            100.0,
        )
    }
}
