//! The paper's numbers (D1-all on the 200 KITTI 2015 augmented training images, Tables 2 and 3).

use stereodnn_model::Preset;
use stereodnn_train::loss::LossPreset;

use crate::spec::{Arm, ArmModel};

/// Table 2: D1-all %, or `None` where the paper has no entry.
pub fn table2_d1_pct(arm: &Arm) -> Option<f64> {
    use LossPreset::{Lidar, LidarPhoto, Photo};
    Some(match (arm.model, arm.loss) {
        (ArmModel::Mono, Photo) => 32.8,
        (ArmModel::Stereo(Preset::NoBottleneck), Lidar) => 21.3,
        (ArmModel::Stereo(Preset::NoBottleneck), Photo) => 18.6,
        (ArmModel::Stereo(Preset::NoBottleneck), LidarPhoto) => 14.5,
        (ArmModel::Stereo(Preset::Correlation), Lidar) => 14.6,
        (ArmModel::Stereo(Preset::Correlation), Photo) => 13.3,
        (ArmModel::Stereo(Preset::Correlation), LidarPhoto) => 12.9,
        (ArmModel::Stereo(Preset::Baseline), Lidar) => 15.0,
        (ArmModel::Stereo(Preset::Baseline), Photo) => 12.9,
        (ArmModel::Stereo(Preset::Baseline), LidarPhoto) => 8.8,
        _ => return None,
    })
}

/// Table 3: D1-all % at lidar+photo, and the network size the paper gives (millions of weights).
pub fn table3(preset: Preset) -> (f64, f64) {
    match preset {
        Preset::NoBottleneck => (14.5, 0.2),
        Preset::Correlation => (12.9, 2.7),
        Preset::Small => (9.8, 1.8),
        Preset::Tiny => (11.9, 0.5),
        Preset::SingleTower => (10.1, 2.8),
        Preset::Baseline => (8.8, 2.8),
        Preset::MlArgmax => (8.7, 3.1),
    }
}

/// The paper's D1-all % for an arm, from Table 3 (lidar+photo stereo) or Table 2.
pub fn paper_d1_pct(arm: &Arm) -> Option<f64> {
    match (arm.model, arm.loss) {
        (ArmModel::Stereo(p), LossPreset::LidarPhoto) => Some(table3(p).0),
        _ => table2_d1_pct(arm),
    }
}
