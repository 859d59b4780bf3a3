//! Calibration file formats.

pub(crate) mod node;
pub(crate) mod opencv;
pub(crate) mod ros;
