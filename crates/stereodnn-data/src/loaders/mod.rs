//! Readers of the published dataset layouts, each behind [`crate::StereoDataset`].
