//! Stereo data for stereodnn.
//!
//! - [`StereoSample`] and the [`StereoDataset`] trait: one type for every source, with
//!   optional dense truth of both views, sparse LIDAR of both views, a noc mask, an object map
//!   and the calibration.
//! - [`synth`]: a generator of synthetic pairs with dense truth and simulated LIDAR
//!   ([`synth::generate`], [`synth::SynthDataset`], [`synth::write_dataset`]).
//! - [`loaders`]: readers of the published layouts (KITTI 2015/2012, KITTI raw with velodyne
//!   scans, MonoDepth split lists, Middlebury 2014 and MiddEval3, SceneFlow FlyingThings3D,
//!   folders of rectified pairs, our synthetic sets).
//! - [`MixedDataset`], [`RescaledDataset`]: several sources mixed into one training set, a
//!   source at another scale.
//! - [`augment`]: crops, scaling, photometric jitter, the paper's preprocessing.
//! - [`occlusion`]: occluded pixels from dense truth, for a loss that weights them.
//! - [`BatchLoader`]: deterministic training batches (a pure function of seed and step) and a
//!   prefetching iterator on worker threads.
//!
//! Conventions: disparity in pixels of the sample's resolution, `left(x, y) ≈ right(x − d, y)`.
#![deny(missing_docs)]

pub mod augment;
mod batch;
pub mod check;
mod error;
pub mod loaders;
mod mix;
pub mod occlusion;
mod sample;
pub mod synth;

pub use batch::{
    augment_sample, derive_seed, epoch_permutation, BatchConfig, BatchIter, BatchLoader, Preprocess,
    TrainBatch,
};
pub use error::DataError;
pub use mix::{MixedDataset, RescaledDataset};
pub use occlusion::OcclusionWeights;
pub use sample::{InMemoryDataset, StereoDataset, StereoSample};
