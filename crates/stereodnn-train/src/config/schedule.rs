//! The learning-rate schedule of a run.

use super::{bad, RunConfig, Schedule};
use crate::TrainError;

impl RunConfig {
    /// The parsed schedule.
    pub fn schedule(&self) -> Result<Schedule, TrainError> {
        match self.optim.schedule.as_str() {
            "constant" => Ok(Schedule::Constant),
            "step" => Ok(Schedule::Step),
            "cosine" => Ok(Schedule::Cosine),
            other => Err(bad("optim.schedule", format!("{other:?}: expected constant, step or cosine"))),
        }
    }

    /// Whether step `step` (0-based) trains only the first 3D conv (`optim.first_conv_only_steps`).
    pub fn first_conv_only(&self, step: u64) -> bool {
        step < self.optim.first_conv_only_steps
    }

    /// The learning rate of `step` (0-based).
    pub fn learning_rate(&self, step: u64) -> f64 {
        let o = &self.optim;
        if self.first_conv_only(step) && o.first_conv_only_lr > 0.0 {
            return o.first_conv_only_lr;
        }
        let warmup = if step < o.warmup_steps { (step + 1) as f64 / o.warmup_steps as f64 } else { 1.0 };
        let scheduled = match self.schedule().unwrap_or(Schedule::Constant) {
            Schedule::Constant => o.lr,
            Schedule::Step => {
                let every = if o.step_every == 0 { (self.run.steps / 2).max(1) } else { o.step_every };
                o.lr * o.gamma.powi((step / every).min(i32::MAX as u64) as i32)
            }
            Schedule::Cosine => {
                let span = self.run.steps.saturating_sub(o.decay_start).max(1);
                let t = (step.saturating_sub(o.decay_start) as f64 / span as f64).min(1.0);
                let f = o.min_factor + (1.0 - o.min_factor) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos());
                o.lr * f
            }
        };
        scheduled * warmup
    }
}
