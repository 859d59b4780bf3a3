//! The Burn model (the one training uses) as a [`DisparityEngine`], on the CPU.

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
pub fn load(source: &ModelSource, max_disp: Option<usize>, readout: Readout) -> Result<Predictor> {
    let label = source.label();
    // The Burn reader allocates each parameter at the shape the metadata implies before comparing
    // it with the file's tensor: an ml-argmax file claiming D = 100000 asks for 360 GB and aborts.
    // The runtime's reader checks names, shapes, dtypes and values without allocating beyond the
    // file's own tensors: let it vet the file.
    Predictor::validate(source)?;
    let device = stereodnn_model::device_from_name("cpu")?;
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

/// An image as the Burn model's input, `[1, 3, H, W]`.
fn burn_image(img: &ImageRgb, device: &burn::prelude::Device) -> burn::tensor::Tensor<4> {
    use burn::tensor::{Tensor, TensorData};
    Tensor::<4>::from_data(TensorData::new(img.data().to_vec(), [1, 3, img.height(), img.width()]), device)
}

/// The values of one of the Burn model's `[1, 1, H, W]` outputs, row-major.
fn burn_values(out: burn::tensor::Tensor<4>) -> Result<Vec<f32>> {
    out.into_data().try_to_vec::<f32>().map_err(|e| anyhow::anyhow!("reading the Burn model's output: {e:?}"))
}
