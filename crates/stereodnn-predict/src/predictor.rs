//! A loaded network, its readout and refinement, predicting left disparities.

use crate::{ModelSource, PredictError, Refinement};
use stereodnn_core::{DisparityMap, ImageRgb, Preset, Readout, View};
use stereodnn_refine::Estimate;
use stereodnn_runtime::{Engine, MemoryPlan, Network, RuntimeError, DEFAULT_MEMORY_BUDGET_BYTES};

/// What runs the network: the pure-Rust runtime ([`Engine`]), or another engine (the binary's
/// Burn model).
pub trait DisparityEngine: Send {
    /// The network's own left disparity of the pair (`mirrored` false), or the second estimate
    /// from the mirrored pair (both images mirrored left-right and swapped, the right view of
    /// that mirrored back), with its confidence when `confident` (and the network has one).
    fn estimate(
        &mut self,
        left: &ImageRgb,
        right: &ImageRgb,
        mirrored: bool,
        confident: bool,
    ) -> Result<Estimate, PredictError>;

    /// Plan for at most `bytes` of peak memory, where the engine can trade memory for time (the
    /// runtime: [`Engine::set_memory_budget`]); others ignore it.
    fn set_memory_budget(&mut self, _bytes: u64) {}

    /// The memory plan of the last inference, for engines that choose one.
    fn memory_plan(&self) -> Option<MemoryPlan> {
        None
    }
}

impl DisparityEngine for Engine {
    fn estimate(
        &mut self,
        left: &ImageRgb,
        right: &ImageRgb,
        mirrored: bool,
        confident: bool,
    ) -> Result<Estimate, PredictError> {
        let plain = |disparity| Estimate { disparity, confidence: None };
        Ok(match (mirrored, confident) {
            (false, false) => plain(self.infer_view(left, right, View::Left)?),
            (false, true) => self.infer_view_with_confidence(left, right, View::Left)?,
            (true, false) => plain(self.infer_mirrored(left, right)?),
            (true, true) => self.infer_mirrored_with_confidence(left, right)?,
        })
    }

    fn set_memory_budget(&mut self, bytes: u64) {
        Engine::set_memory_budget(self, bytes);
    }

    fn memory_plan(&self) -> Option<MemoryPlan> {
        Engine::memory_plan(self)
    }
}

/// The runtime network of `source`, with errors naming the model (the runtime reads bytes and
/// calls them `<memory>`). Also the validating reader for other engines: it checks names, shapes,
/// dtypes and values without allocating beyond the file's own tensors.
pub(crate) fn runtime_network(source: &ModelSource) -> Result<Network, PredictError> {
    let label = source.label();
    Network::from_bytes(source.bytes(), None).map_err(|e| match e {
        RuntimeError::Format { reason, .. } if reason.starts_with("unexpected") => {
            PredictError::Invalid { label, reason }
        }
        RuntimeError::Format { reason, .. } => {
            PredictError::Invalid { label, reason: format!("not a valid safetensors file: {reason}") }
        }
        source => PredictError::Load { label, source },
    })
}

/// A loaded model ready to predict left disparities.
pub struct Predictor {
    engine: Box<dyn DisparityEngine>,
    preset: Preset,
    max_disp_px: usize,
    trained_max_disp_px: usize,
    readout: Readout,
    refine: Option<Refinement>,
    memory_budget: u64,
    right_context_px: usize,
    label: String,
    name: String,
}

impl Predictor {
    /// `source` on the pure-Rust runtime; `max_disp_px` overrides the file's maximum disparity
    /// (soft-argmax presets only: their weights do not depend on it); soft-argmax networks read
    /// disparity out by `readout`.
    pub fn runtime(
        source: &ModelSource,
        max_disp_px: Option<usize>,
        readout: Readout,
    ) -> Result<Self, PredictError> {
        let net = runtime_network(source)?;
        let trained = net.max_disp();
        let net = match max_disp_px {
            Some(d) if d != trained => net.with_max_disp(d).map_err(|e| PredictError::MaxDisparity {
                label: source.label(),
                max_disp_px: d,
                source: e,
            })?,
            _ => net,
        };
        let (preset, max_disp) = (net.preset(), net.max_disp());
        let engine = Box::new(Engine::new(net.with_readout(readout)));
        Ok(Self::from_engine(engine, source, preset, max_disp, trained, readout))
    }

    /// Checks that `source` holds a network this build can run, without keeping it: the
    /// validation other engines' readers rely on.
    pub fn validate(source: &ModelSource) -> Result<(), PredictError> {
        runtime_network(source).map(drop)
    }

    /// A predictor over another engine, already loaded from `source` at `max_disp_px`
    /// (`trained_max_disp_px` being the file's).
    pub fn from_engine(
        engine: Box<dyn DisparityEngine>,
        source: &ModelSource,
        preset: Preset,
        max_disp_px: usize,
        trained_max_disp_px: usize,
        readout: Readout,
    ) -> Self {
        Self {
            engine,
            preset,
            max_disp_px,
            trained_max_disp_px,
            readout,
            refine: None,
            memory_budget: DEFAULT_MEMORY_BUDGET_BYTES,
            right_context_px: Self::DEFAULT_RIGHT_CONTEXT_PX,
            label: source.label(),
            name: source.name(),
        }
    }

    /// The network.
    pub fn preset(&self) -> Preset {
        self.preset
    }

    /// Maximum disparity this predictor runs at, px at network resolution.
    pub fn max_disp(&self) -> usize {
        self.max_disp_px
    }

    /// Maximum disparity the weights were trained at.
    pub fn trained_max_disp(&self) -> usize {
        self.trained_max_disp_px
    }

    /// Whether the maximum disparity can be changed (soft-argmax weights do not depend on it;
    /// ML-argmax regresses disparity with D-channel convolutions).
    pub fn max_disp_is_free(&self) -> bool {
        !self.preset.ml_argmax()
    }

    /// The readout this predictor uses, `None` for ML-argmax networks (which have none).
    pub fn readout(&self) -> Option<Readout> {
        (!self.preset.ml_argmax()).then_some(self.readout)
    }

    /// The refinement applied to every prediction (`None`: the network's own).
    pub fn refine(&self) -> Option<Refinement> {
        self.refine
    }

    /// This predictor with `refine` applied to every prediction (`None`: the network's own).
    /// The mirrored pair needs a network trained with a right view.
    pub fn with_refine(mut self, refine: Option<Refinement>) -> Result<Self, PredictError> {
        if refine.is_some_and(|r| r.mirrored_pair) && !self.preset.twin() {
            return Err(PredictError::NoRightView { label: self.label, preset: self.preset });
        }
        self.refine = refine;
        Ok(self)
    }

    /// This predictor planning for at most `bytes` of peak memory (default
    /// [`DEFAULT_MEMORY_BUDGET_BYTES`]): the runtime keeps the full-size 3D level's skip whole,
    /// computing it once, when its estimate fits, and recomputes it otherwise
    /// ([`stereodnn_runtime::plan_memory`]); the outputs are the same either way.
    pub fn with_memory_budget(mut self, bytes: u64) -> Self {
        self.memory_budget = bytes;
        self.engine.set_memory_budget(bytes);
        self
    }

    /// The memory budget the engine plans for.
    pub fn memory_budget(&self) -> u64 {
        self.memory_budget
    }

    /// The memory plan of the last prediction (`None` before the first, or for engines without
    /// one).
    pub fn memory_plan(&self) -> Option<MemoryPlan> {
        self.engine.memory_plan()
    }

    /// The model in one line for messages (name, and where its card is for a bundled model).
    pub fn label(&self) -> &str {
        &self.label
    }

    /// The model's short name (bundled name or file path) for reports.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Columns of edge-replicated image the network sees beyond the right border unless told
    /// otherwise (`with_right_context`). Its convolutions pad with zeros, which beside the last
    /// columns reads as a surface the scene does not have; replicated columns push that edge out
    /// of the map (docs/RESULTS.md measures it).
    pub const DEFAULT_RIGHT_CONTEXT_PX: usize = 0;

    /// The same predictor with `px` columns of context beyond the right border (0: none).
    pub fn with_right_context(mut self, px: usize) -> Self {
        self.right_context_px = px;
        self
    }

    /// Columns of context beyond the right border.
    pub fn right_context_px(&self) -> usize {
        self.right_context_px
    }

    /// The engine's estimate of the pair extended by the right-border context, cut back to the
    /// pair's width.
    fn run(
        &mut self,
        left: &ImageRgb,
        right: &ImageRgb,
        mirrored: bool,
        confident: bool,
    ) -> Result<Estimate, PredictError> {
        let px = self.right_context_px;
        if px == 0 {
            return self.engine.estimate(left, right, mirrored, confident);
        }
        let (l, r) = (left.extended_right(px), right.extended_right(px));
        Ok(self.engine.estimate(&l, &r, mirrored, confident)?.first_columns(left.width()))
    }

    /// Left disparity of a rectified pair (same size), in pixels, refined.
    pub fn predict(&mut self, left: &ImageRgb, right: &ImageRgb) -> Result<DisparityMap, PredictError> {
        let Some(refine) = self.refine else {
            return Ok(self.run(left, right, false, false)?.disparity);
        };
        let confident = refine.uses_confidence();
        let raw = self.run(left, right, false, confident)?;
        refine.apply(&raw, left, || self.run(left, right, true, confident))
    }

    /// [`Self::predict`]'s map with the network's confidence per pixel (row-major, in `[0, 1]`:
    /// the readout window's softmax mass; `None` for ML-argmax networks, which have none), from one
    /// network run. The map is the one `predict` gives, to the bit.
    pub fn predict_with_confidence(
        &mut self,
        left: &ImageRgb,
        right: &ImageRgb,
    ) -> Result<(DisparityMap, Option<Vec<f32>>), PredictError> {
        let raw = self.run(left, right, false, true)?;
        let Some(refine) = self.refine else {
            return Ok((raw.disparity, raw.confidence));
        };
        // The refinement sees the confidence only when it weighs votes by it, as in `predict`.
        let confident = refine.uses_confidence();
        let vote = Estimate {
            disparity: raw.disparity,
            confidence: if confident { raw.confidence.clone() } else { None },
        };
        let map = refine.apply(&vote, left, || self.run(left, right, true, confident))?;
        Ok((map, raw.confidence))
    }

    /// The network's own estimate before any refinement (see [`DisparityEngine::estimate`]).
    pub fn estimate(
        &mut self,
        left: &ImageRgb,
        right: &ImageRgb,
        mirrored: bool,
        confident: bool,
    ) -> Result<Estimate, PredictError> {
        self.run(left, right, mirrored, confident)
    }
}

/// A maximum disparity that fits an image `width_px` wide when the user gives none: a fifth of
/// the width (the range of KITTI and Middlebury scenes), rounded up to a multiple of 16, within
/// [16, 256].
pub fn auto_max_disp(width_px: usize) -> usize {
    (width_px / 5).div_ceil(16).clamp(1, 16) * 16
}

/// The maximum disparity the commands run a soft-argmax network at for an image `width_px` wide
/// (at network resolution) when none is given: [`auto_max_disp`], kept even and within the width.
pub fn max_disp_for_width(width_px: usize) -> usize {
    auto_max_disp(width_px).min(width_px / 2 * 2).max(2)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `width × height` image of grey `background` whose `channel` is `texture` shifted left by
    /// `shift` px (the right view of a pair at disparity `shift`), the last column repeated.
    fn textured(
        width: usize,
        height: usize,
        background: f32,
        channel: usize,
        shift: usize,
        texture: impl Fn(usize, usize) -> f32,
    ) -> ImageRgb {
        let mut img = ImageRgb::filled(width, height, [background; 3]).unwrap();
        for y in 0..height {
            for x in 0..width {
                img.set(channel, x, y, texture((x + shift).min(width - 1), y));
            }
        }
        img
    }

    #[test]
    fn auto_max_disp_is_a_fifth_of_the_width() {
        assert_eq!(auto_max_disp(320), 64);
        assert_eq!(auto_max_disp(1242), 256);
        assert_eq!(auto_max_disp(40), 16);
        assert_eq!(auto_max_disp(640), 128);
    }

    #[test]
    fn the_runtime_predictor_matches_the_engine_and_refines() {
        let source = ModelSource::resolve(Some("tiny-synth-v6")).unwrap();
        let mut p = Predictor::runtime(&source, Some(16), Readout::DEFAULT).unwrap();
        assert_eq!((p.preset(), p.max_disp(), p.trained_max_disp()), (Preset::Tiny, 16, 64));
        let texture = |x: usize, y: usize| (((x * 7 + y * 13) % 17) as f32) / 16.0;
        let image = |shift: usize| {
            let mut img = ImageRgb::filled(64, 32, [0.5; 3]).unwrap();
            for y in 0..32 {
                for x in 0..64 {
                    let v = texture((x + shift).min(63), y);
                    img.set(0, x, y, v);
                    img.set(1, x, y, 1.0 - v);
                }
            }
            img
        };
        let (left, right) = (image(0), image(3));
        let raw = p.predict(&left, &right).unwrap();
        let mut engine = Engine::new(
            runtime_network(&source).unwrap().with_max_disp(16).unwrap().with_readout(Readout::DEFAULT),
        );
        assert_eq!(raw.values_px(), engine.infer(&left, &right).unwrap().values_px());
        let mut p = p.with_refine(Some(Refinement::DEFAULT)).unwrap();
        let refined = p.predict(&left, &right).unwrap();
        let est = engine.estimate(&left, &right, false, true).unwrap();
        let expected =
            Refinement::DEFAULT.apply(&est, &left, || engine.estimate(&left, &right, true, true)).unwrap();
        assert_eq!(refined.values_px(), expected.values_px());
    }

    #[test]
    fn right_context_runs_the_extended_pair_and_keeps_the_pairs_width() {
        let source = ModelSource::resolve(Some("tiny-synth-v6")).unwrap();
        let texture = |x: usize, y: usize| (((x * 7 + y * 13) % 17) as f32) / 16.0;
        let (left, right) = (textured(52, 32, 0.5, 1, 0, texture), textured(52, 32, 0.5, 1, 2, texture));
        let mut plain = Predictor::runtime(&source, Some(16), Readout::DEFAULT).unwrap();
        let mut p = Predictor::runtime(&source, Some(16), Readout::DEFAULT).unwrap().with_right_context(12);
        assert_eq!(p.right_context_px(), 12);
        let map = p.predict(&left, &right).unwrap();
        assert_eq!((map.width(), map.height()), (52, 32));
        let wide = plain.predict(&left.extended_right(12), &right.extended_right(12)).unwrap();
        assert_eq!(map, wide.first_columns(52));
        assert_ne!(map, plain.predict(&left, &right).unwrap(), "the context changed nothing");
        let (with_conf, conf) = p.predict_with_confidence(&left, &right).unwrap();
        assert_eq!(with_conf, map);
        assert_eq!(conf.map(|c| c.len()), Some(52 * 32));
    }

    #[test]
    fn predict_with_confidence_gives_predicts_map() {
        let source = ModelSource::resolve(Some("tiny-synth-v6")).unwrap();
        let texture = |x: usize, y: usize| (((x * 5 + y * 11) % 13) as f32) / 12.0;
        let (left, right) = (textured(48, 24, 0.3, 2, 0, texture), textured(48, 24, 0.3, 2, 2, texture));
        let mirrored = Refinement { mirrored_pair: true, ..Refinement::DEFAULT };
        for refine in [None, Some(Refinement::DEFAULT), Some(mirrored)] {
            let mut p =
                Predictor::runtime(&source, Some(16), Readout::DEFAULT).unwrap().with_refine(refine).unwrap();
            let plain = p.predict(&left, &right).unwrap();
            let (map, confidence) = p.predict_with_confidence(&left, &right).unwrap();
            assert_eq!(map, plain, "{refine:?}");
            let confidence = confidence.expect("a soft-argmax network has a confidence");
            assert_eq!(confidence.len(), 48 * 24);
            assert!(confidence.iter().all(|c| (0.0..=1.0 + 1e-6).contains(c)), "{refine:?}");
        }
    }

    #[test]
    fn the_memory_budget_picks_the_plan_not_the_map() {
        let source = ModelSource::resolve(Some("tiny-synth-v6")).unwrap();
        let mut img = ImageRgb::filled(64, 32, [0.5; 3]).unwrap();
        for y in 0..32 {
            for x in 0..64 {
                img.set(1, x, y, (((x * 7 + y * 3) % 11) as f32) / 10.0);
            }
        }
        let shifted = img.mirrored();
        let mut maps = Vec::new();
        for budget in [0, u64::MAX] {
            let mut p =
                Predictor::runtime(&source, Some(16), Readout::DEFAULT).unwrap().with_memory_budget(budget);
            assert_eq!((p.memory_budget(), p.memory_plan()), (budget, None));
            maps.push(p.predict(&img, &shifted).unwrap());
            let plan = p.memory_plan().unwrap();
            assert_eq!(plan.budget_bytes, budget);
            assert_eq!(plan.computes_level0_once(), budget == u64::MAX, "{plan:?}");
        }
        assert_eq!(maps[0], maps[1]);
    }

    #[test]
    fn the_commands_max_disparity_stays_even_and_inside_the_image() {
        assert_eq!(max_disp_for_width(320), 64);
        assert_eq!(max_disp_for_width(41), 16);
        assert_eq!(max_disp_for_width(13), 12);
        assert_eq!(max_disp_for_width(1), 2);
    }
}
