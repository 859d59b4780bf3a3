//! Checking a parsed run configuration, each refusal naming its key.

use super::{bad, DataSource, RunConfig, Schedule};
use crate::TrainError;

impl RunConfig {
    /// Checks values and their combinations.
    pub fn validate(&self) -> Result<(), TrainError> {
        let d = self.model.max_disp;
        if d < 2 || !d.is_multiple_of(2) {
            return Err(bad("model.max_disp", format!("{d} must be an even number of pixels ≥ 2")));
        }
        if let Some([lo, hi]) = self.model.max_disp_from_truth {
            let key = "model.max_disp_from_truth";
            if !(lo.is_finite() && hi.is_finite() && lo >= 1.0 && lo <= hi) {
                return Err(bad(
                    key,
                    format!(
                        "[{lo}, {hi}] must satisfy 1 ≤ lo ≤ hi (factors on the largest target disparity)"
                    ),
                ));
            }
            let soft = self.model.preset.parse::<stereodnn_model::Preset>().ok().is_none_or(|p| {
                stereodnn_model::StereoNetConfig::preset(p, d).aggregator
                    == stereodnn_model::AggregatorKind::SoftArgmax
            });
            if !soft {
                return Err(bad(
                    key,
                    format!("{}: an ML-argmax network has weights for one D only", self.model.preset),
                ));
            }
        }
        let b = &self.batch;
        if b.size == 0 {
            return Err(bad("batch.size", "must be at least 1"));
        }
        if b.crop_width < 8 || b.crop_height < 8 {
            return Err(bad(
                "batch.crop_width",
                format!("{}×{} is too small (≥ 8×8)", b.crop_width, b.crop_height),
            ));
        }
        if d >= b.crop_width {
            return Err(bad(
                "model.max_disp",
                format!("{d} px is not smaller than the crop width {}", b.crop_width),
            ));
        }
        if !(b.scale_min > 0.0 && b.scale_min <= b.scale_max && b.scale_max.is_finite()) {
            return Err(bad(
                "batch.scale_min",
                format!("({}, {}) must satisfy 0 < min ≤ max", b.scale_min, b.scale_max),
            ));
        }
        self.loss_weights()?;
        self.loss_weights_without_target()?;
        if !matches!(self.loss.supervision.as_str(), "lidar" | "dense") {
            return Err(bad(
                "loss.supervision",
                format!("{:?}: expected lidar or dense", self.loss.supervision),
            ));
        }
        for (key, weight) in [
            ("loss.occluded_weight", self.loss.occluded_weight),
            ("loss.out_of_view_weight", self.loss.out_of_view_weight),
        ] {
            let Some(w) = weight else { continue };
            if !(w.is_finite() && w > 0.0) {
                return Err(bad(key, format!("{w} must be positive")));
            }
            if self.loss.supervision != "dense" {
                return Err(bad(
                    key,
                    "needs supervision = \"dense\": occlusion is found from dense truth".to_string(),
                ));
            }
        }
        if let Some(n) = self.loss.photo_scales {
            if !(1..=6).contains(&n) {
                return Err(bad("loss.photo_scales", format!("{n}: expected 1 to 6 pyramid levels")));
            }
        }
        let o = &self.optim;
        if !(o.lr.is_finite() && o.lr > 0.0) {
            return Err(bad("optim.lr", format!("{} must be positive", o.lr)));
        }
        if !(o.first_conv_only_lr.is_finite() && o.first_conv_only_lr >= 0.0) {
            return Err(bad("optim.first_conv_only_lr", format!("{} must be ≥ 0", o.first_conv_only_lr)));
        }
        if o.first_conv_only_steps >= self.run.steps.max(1) {
            return Err(bad(
                "optim.first_conv_only_steps",
                format!(
                    "{} leaves no step of the run's {} for the whole network",
                    o.first_conv_only_steps, self.run.steps
                ),
            ));
        }
        self.schedule()?;
        if !(o.gamma > 0.0 && o.gamma <= 1.0) {
            return Err(bad("optim.gamma", format!("{} must be in (0, 1]", o.gamma)));
        }
        if !(o.min_factor >= 0.0 && o.min_factor <= 1.0) {
            return Err(bad("optim.min_factor", format!("{} must be in [0, 1]", o.min_factor)));
        }
        if o.decay_start > 0 && self.schedule()? != Schedule::Cosine {
            return Err(bad(
                "optim.decay_start",
                format!("applies to the cosine schedule, not {:?}", o.schedule),
            ));
        }
        if o.decay_start > 0 && o.decay_start >= self.run.steps {
            return Err(bad(
                "optim.decay_start",
                format!("{} leaves no step of the run's {} to decay over", o.decay_start, self.run.steps),
            ));
        }
        if o.warmup_steps > 0 && o.warmup_steps >= self.run.steps {
            return Err(bad(
                "optim.warmup_steps",
                format!(
                    "{} leaves no step of the run's {} after the warm-up",
                    o.warmup_steps, self.run.steps
                ),
            ));
        }
        if o.decay_start > 0 && o.warmup_steps > o.decay_start {
            return Err(bad(
                "optim.warmup_steps",
                format!(
                    "{} ends after the decay starts (optim.decay_start = {})",
                    o.warmup_steps, o.decay_start
                ),
            ));
        }
        if self.run.steps == 0 {
            return Err(bad("run.steps", "must be at least 1"));
        }
        if self.run.keep_checkpoints == 0 {
            return Err(bad("run.keep_checkpoints", "must be at least 1"));
        }
        // The name only: whether this build and machine have that device is the trainer's to say.
        if !stereodnn_model::device::is_device_name(&self.run.device) {
            return Err(bad(
                "run.device",
                format!("{:?}: expected {}", self.run.device, stereodnn_model::DEVICE_NAMES),
            ));
        }
        validate_source("data.train", &self.data.train)?;
        for (k, m) in self.data.mix.iter().enumerate() {
            validate_source(&format!("data.mix[{k}]"), m)?;
        }
        if self.data.train.repeat.is_some() {
            return Err(bad("data.train.repeat", "only [[data.mix]] sources take a repeat count"));
        }
        if let Some(v) = &self.data.val {
            validate_source("data.val", v)?;
        } else if self.data.train.holdout <= 0.0 {
            return Err(bad("data.val", "no validation set: give [data.val] or data.train.holdout > 0"));
        }
        if self.data.val_max_samples == 0 {
            return Err(bad("data.val_max_samples", "must be at least 1"));
        }
        Ok(())
    }
}

fn validate_source(key: &str, s: &DataSource) -> Result<(), TrainError> {
    let kinds = || format!("synthetic, auto, {}", stereodnn_data::loaders::DATASET_KINDS.join(", "));
    match s.kind.as_str() {
        "synthetic" => {
            if s.count.unwrap_or(0) == 0 {
                return Err(bad(&format!("{key}.count"), "a synthetic source needs count ≥ 1"));
            }
        }
        k if k == "auto" || stereodnn_data::loaders::DATASET_KINDS.contains(&k) => {
            if s.path.is_none() {
                return Err(bad(&format!("{key}.path"), format!("a {k} source needs a path")));
            }
            if s.split.is_some() && k != "kitti-raw" {
                return Err(bad(&format!("{key}.split"), "only kitti-raw sources take a split list"));
            }
        }
        other => return Err(bad(&format!("{key}.kind"), format!("{other:?}: expected one of {}", kinds()))),
    }
    if let Some(f) = s.scale {
        if !(f.is_finite() && f > 0.0 && f <= 4.0) {
            return Err(bad(&format!("{key}.scale"), format!("{f} must be in (0, 4]")));
        }
    }
    if s.repeat == Some(0) {
        return Err(bad(&format!("{key}.repeat"), "must be at least 1"));
    }
    if !(0.0..1.0).contains(&s.holdout) {
        return Err(bad(&format!("{key}.holdout"), format!("{} must be in [0, 1)", s.holdout)));
    }
    Ok(())
}
