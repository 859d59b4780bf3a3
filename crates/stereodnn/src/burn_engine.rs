//! The Burn model (the one training uses) as a [`DisparityEngine`], on the CPU (flex) or a GPU
//! (`--device wgpu|cuda`).

use anyhow::{bail, Context, Result};
use stereodnn_core::{DisparityMap, ImageRgb, Readout, View};
use stereodnn_predict::{DisparityEngine, ModelSource, PredictError, Predictor};
use stereodnn_refine::Estimate;

/// A loaded Burn network with its device and readout.
struct BurnEngine {
    net: stereodnn_model::StereoNet,
    device: burn::prelude::Device,
    readout: Readout,
}

/// `source` on the Burn model; the Burn network's maximum disparity is the file's.
pub fn load(
    source: &ModelSource,
    max_disp: Option<usize>,
    readout: Readout,
    device: &str,
) -> Result<Predictor> {
    let label = source.label();
    // The Burn reader allocates each parameter at the shape the metadata implies before comparing
    // it with the file's tensor: an ml-argmax file claiming D = 100000 asks for 360 GB and aborts.
    // The runtime's reader checks names, shapes, dtypes and values without allocating beyond the
    // file's own tensors: let it vet the file.
    Predictor::validate(source)?;
    let device = stereodnn_model::device_from_name(device)?;
    let (net, meta) =
        stereodnn_model::weights::from_bytes(source.bytes(), &device, &source.path_for_errors())
            .with_context(|| format!("loading model {label}"))?;
    let trained = meta.max_disp;
    if let Some(d) = max_disp.filter(|d| *d != trained) {
        bail!("model {label} was trained at max disparity {trained}; --max-disp {d} is not supported yet");
    }
    let (preset, max_disp) = (net.config().preset, net.config().max_disp);
    let engine = Box::new(BurnEngine { net, device, readout });
    Ok(Predictor::from_engine(engine, source, preset, max_disp, trained, readout))
}

impl DisparityEngine for BurnEngine {
    fn estimate(
        &mut self,
        left: &ImageRgb,
        right: &ImageRgb,
        mirrored: bool,
        confident: bool,
    ) -> Result<Estimate, PredictError> {
        let run = || -> Result<Estimate> {
            if mirrored {
                let (l, r) = (right.mirrored(), left.mirrored());
                Ok(self.view(&l, &r, View::Right, confident)?.mirrored())
            } else {
                self.view(left, right, View::Left, confident)
            }
        };
        run().map_err(|e| PredictError::Engine(e.into()))
    }
}

impl BurnEngine {
    /// The network's own disparity of `view` of the pair, with its confidence when `confident`
    /// (and the network has one).
    fn view(&self, left: &ImageRgb, right: &ImageRgb, view: View, confident: bool) -> Result<Estimate> {
        if stereodnn_model::device::is_cpu(&self.device) {
            return self.view_on_device(left, right, view, confident);
        }
        let (w, h) = (left.width(), left.height());
        check_largest_tensor(&self.device, self.net.config(), h, w, 1)
            .with_context(|| format!("the Burn model at {w}×{h}, D = {}", self.net.config().max_disp))?;
        self.guarded(left, || self.view_on_device(left, right, view, confident))
    }

    /// `run`, with a panic of the GPU backend (an allocation it cannot make, a buffer over the
    /// adapter's limits) turned into an error that gives the network's memory estimate and what to
    /// change. Burn's GPU backends report running out of memory by panicking, and no figure of the
    /// device's free memory is available beforehand, so this boundary is where it can be caught.
    fn guarded(&self, left: &ImageRgb, run: impl FnOnce() -> Result<Estimate>) -> Result<Estimate> {
        let cause = match catch_backend_panic(run) {
            Ok(result) => return result,
            Err(cause) => cause,
        };
        let config = self.net.config();
        let (w, h) = (left.width(), left.height());
        let need = config
            .layer_table()
            .map(|t| format!("about {:.2} GB", t.peak_inference_bytes(h, w) as f64 / 1e9))
            .unwrap_or_else(|_| "an unknown amount".into());
        bail!(
            "the Burn model on {} failed at {w}×{h}, D = {} ({cause}): one view needs {need} of device \
             memory (peak activations); run at a smaller size (--scale 0.5), a smaller --max-disp, or on \
             the CPU (--device cpu, or the runtime without --device)",
            stereodnn_model::device_label(&self.device),
            config.max_disp,
        )
    }

    fn view_on_device(
        &self,
        left: &ImageRgb,
        right: &ImageRgb,
        view: View,
        confident: bool,
    ) -> Result<Estimate> {
        let (l, r) = (burn_image(left, &self.device), burn_image(right, &self.device));
        let (out, confidence) = if confident {
            self.net.try_infer_view_with_confidence(l, r, view, self.readout)?
        } else {
            (self.net.try_infer_view_with(l, r, view, self.readout)?, None)
        };
        let confidence = confidence.map(burn_values).transpose()?;
        Ok(Estimate {
            disparity: DisparityMap::from_dense(left.width(), left.height(), burn_values(out)?)?,
            confidence,
        })
    }
}

/// Refuses a `batch` of `width × height` inputs whose largest activation of `config` is over the
/// largest buffer `device` can hold (wgpu states one: 128 MiB on lavapipe), before anything runs.
pub fn check_largest_tensor(
    device: &burn::prelude::Device,
    config: &stereodnn_model::StereoNetConfig,
    height: usize,
    width: usize,
    batch: usize,
) -> Result<()> {
    let Some(limit) = stereodnn_model::device::max_buffer_bytes(device) else { return Ok(()) };
    let costs = config.layer_table()?.layer_costs(height, width);
    let Some(largest) = costs.iter().max_by_key(|l| l.output_values) else { return Ok(()) };
    let bytes = 4 * batch as u64 * largest.output_values;
    if bytes > limit {
        bail!(
            "its largest tensor ({}) needs {:.2} GB, over the {:.2} GB that {} holds in one buffer; run at a \
             smaller size or D, or on the CPU (--device cpu)",
            largest.name,
            bytes as f64 / 1e9,
            limit as f64 / 1e9,
            stereodnn_model::device_label(device)
        );
    }
    Ok(())
}

/// `run`'s value, or the first line of its panic's message. The panic hook is silenced meanwhile,
/// so the caller's error is the one line the user sees. For the GPU backends only: they panic where
/// an allocation fails; flex and our own code return errors.
pub fn catch_backend_panic<T>(run: impl FnOnce() -> T) -> Result<T, String> {
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(run));
    std::panic::set_hook(previous);
    outcome.map_err(|payload| {
        let message = payload
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| payload.downcast_ref::<&str>().copied())
            .unwrap_or("a panic without a message");
        message.lines().next().unwrap_or_default().to_string()
    })
}

/// An image as the Burn model's input, `[1, 3, H, W]`.
fn burn_image(img: &ImageRgb, device: &burn::prelude::Device) -> burn::tensor::Tensor<4> {
    use burn::tensor::{Tensor, TensorData};
    Tensor::<4>::from_data(TensorData::new(img.data().to_vec(), [1, 3, img.height(), img.width()]), device)
}

/// The values of one of the Burn model's `[1, 1, H, W]` outputs, row-major.
fn burn_values(out: burn::tensor::Tensor<4>) -> Result<Vec<f32>> {
    out.into_data().try_to_vec::<f32>().map_err(|e| anyhow::anyhow!("reading the Burn model's output: {e:?}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_backend_panic_becomes_its_first_line() {
        assert_eq!(catch_backend_panic(|| 3), Ok(3));
        let cause = catch_backend_panic(|| -> u8 { panic!("Out of memory: 9 GB asked\nbacktrace") });
        assert_eq!(cause, Err("Out of memory: 9 GB asked".to_string()));
        let cause = catch_backend_panic(|| -> u8 { std::panic::panic_any(7u32) });
        assert_eq!(cause, Err("a panic without a message".to_string()));
    }
}
