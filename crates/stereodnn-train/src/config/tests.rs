//! Tests of the run configuration.

use super::extends::MAX_EXTENDS_DEPTH;
use super::*;

const EXAMPLE: &str = r#"
[model]
preset = "tiny"
max_disp = 32

[data.train]
kind = "synthetic"
count = 64
width = 128
height = 64
seed = 1

[data.val]
kind = "synthetic"
count = 8
width = 128
height = 64
seed = 1001

[batch]
crop_width = 128
crop_height = 64

[run]
steps = 300
"#;

#[test]
fn parses_the_example_with_defaults() {
    let c = RunConfig::from_toml_str(EXAMPLE).unwrap();
    assert_eq!(c.model.preset, "tiny");
    assert_eq!(c.batch.size, 1);
    assert_eq!(c.optim.lr, 1e-4);
    assert_eq!(c.loss_weights().unwrap(), LossPreset::LidarPhoto.weights());
    assert_eq!(c.run.device, "cpu");
    // Round trip through the saved form.
    let again = RunConfig::from_toml_str(&c.to_toml_string().unwrap()).unwrap();
    assert_eq!(again, c);
}

#[test]
fn the_training_readout_is_full_unless_set_and_round_trips() {
    let c = RunConfig::from_toml_str(EXAMPLE).unwrap();
    assert_eq!(c.model.readout, Readout::Full);
    assert!(!c.to_toml_string().unwrap().contains("readout"), "the default is not written out");
    let c = c.with_overrides(&["model.readout={ kind = \"peak\", radius_px = 4 }".into()]).unwrap();
    assert_eq!(c.model.readout, Readout::Peak { radius_px: 4 });
    let again = RunConfig::from_toml_str(&c.to_toml_string().unwrap()).unwrap();
    assert_eq!(again, c);
    assert!(c.with_overrides(&["model.readout={ kind = \"mode\" }".into()]).is_err());
}

#[test]
fn the_occluded_weight_needs_dense_truth_and_sets_the_target() {
    let c = RunConfig::from_toml_str(EXAMPLE).unwrap();
    assert_eq!(c.loss.target(), Target::Lidar);
    let dense = c.with_overrides(&["loss.supervision=dense".into()]).unwrap();
    assert_eq!(dense.loss.target(), Target::Dense(OcclusionWeights::NONE));
    assert!(!dense.to_toml_string().unwrap().contains("_weight"), "unset is not written");
    let w = dense.with_overrides(&["loss.occluded_weight=4".into()]).unwrap();
    assert_eq!(w.loss.target(), Target::Dense(OcclusionWeights { hidden: 4.0, out_of_view: 4.0 }));
    assert_eq!(RunConfig::from_toml_str(&w.to_toml_string().unwrap()).unwrap(), w);
    let border = dense.with_overrides(&["loss.out_of_view_weight=3".into()]).unwrap();
    assert_eq!(border.loss.target(), Target::Dense(OcclusionWeights { hidden: 1.0, out_of_view: 3.0 }));
    for bad in ["loss.occluded_weight=0", "loss.occluded_weight=-2", "loss.out_of_view_weight=0"] {
        assert!(dense.with_overrides(&[bad.into()]).is_err(), "{bad} accepted");
    }
}

#[test]
fn photo_scales_default_to_the_papers_one_and_are_bounded() {
    let c = RunConfig::from_toml_str(EXAMPLE).unwrap();
    assert_eq!(c.loss.photo_scales(), 1);
    assert!(!c.to_toml_string().unwrap().contains("photo_scales"), "unset is not written");
    let four = c.with_overrides(&["loss.photo_scales=4".into()]).unwrap();
    assert_eq!(four.loss.photo_scales(), 4);
    assert_eq!(RunConfig::from_toml_str(&four.to_toml_string().unwrap()).unwrap(), four);
    for bad in ["loss.photo_scales=0", "loss.photo_scales=7"] {
        assert!(c.with_overrides(&[bad.into()]).is_err(), "{bad} accepted");
    }
}

#[test]
fn overrides_replace_values_and_create_keys() {
    let c = RunConfig::from_toml_str(EXAMPLE).unwrap();
    let c = c
        .with_overrides(&[
            "run.steps=20".into(),
            "optim.lr=3e-4".into(),
            "loss.preset=photo".into(),
            "loss.smooth=0.5".into(),
            "run.out=/tmp/x y".into(),
        ])
        .unwrap();
    assert_eq!(c.run.steps, 20);
    assert_eq!(c.optim.lr, 3e-4);
    let w = c.loss_weights().unwrap();
    assert_eq!((w.image, w.lidar, w.lr, w.smooth), (1.0, 0.0, 1.0, 0.5));
    assert_eq!(c.run.out, PathBuf::from("/tmp/x y"));
}

#[test]
fn bad_values_name_the_key() {
    let c = RunConfig::from_toml_str(EXAMPLE).unwrap();
    for (o, key) in [
        ("model.max_disp=31", "model.max_disp"),
        ("optim.lr=-1", "optim.lr"),
        ("loss.preset=\"lidar-only\"", "loss.preset"),
        ("loss.without_target=\"photometric\"", "loss.without_target"),
        ("loss.without_target_scale=0", "loss.without_target_scale"),
        ("loss.without_target_scale=-0.5", "loss.without_target_scale"),
        ("loss.occluded_weight=4", "loss.occluded_weight"), // the example supervises with LIDAR
        ("loss.out_of_view_weight=4", "loss.out_of_view_weight"),
        ("data.train.scale=0", "data.train.scale"),
        ("data.train.repeat=2", "data.train.repeat"),
        ("optim.schedule=linear", "optim.schedule"),
        ("run.device=tpu", "run.device"),
        ("data.train.kind=kitti2015", "data.train.path"),
        ("data.train.kind=imagenet", "data.train.kind"),
        ("model.max_disp_from_truth=[0.9, 2.0]", "model.max_disp_from_truth"),
        ("model.max_disp_from_truth=[2.0, 1.5]", "model.max_disp_from_truth"),
    ] {
        match c.with_overrides(&[o.into()]) {
            Err(TrainError::Config { key: k, .. }) => assert_eq!(k, key, "override {o}"),
            other => panic!("override {o}: expected a config error, got {other:?}"),
        }
    }
    // A per-step D needs weights that do not depend on D.
    let per_step = ["model.max_disp_from_truth=[1.1, 2.0]".into()];
    assert_eq!(c.with_overrides(&per_step).unwrap().model.max_disp_from_truth, Some([1.1, 2.0]));
    let ml = ["model.preset=\"ml-argmax\"".into(), "model.max_disp_from_truth=[1.1, 2.0]".into()];
    assert!(
        matches!(c.with_overrides(&ml), Err(TrainError::Config { key, .. }) if key == "model.max_disp_from_truth")
    );
    // Device names are checked by name; whether the build has the device is the trainer's to say.
    for ok in ["run.device=\"wgpu\"", "run.device=\"cuda:1\"", "run.device=\"auto\""] {
        assert!(c.with_overrides(&[ok.into()]).is_ok(), "{ok}");
    }
    assert!(c.with_overrides(&["run.stepz=3".into()]).is_err(), "unknown keys are refused");
    assert!(c.with_overrides(&["nonsense".into()]).is_err());
}

#[test]
fn a_config_extends_its_base_key_by_key() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("base.toml"), EXAMPLE).unwrap();
    std::fs::create_dir(dir.path().join("stages")).unwrap();
    let stage = dir.path().join("stages/next.toml");
    std::fs::write(&stage, "extends = \"../base.toml\"\n[run]\nseed = 77\n[optim]\nlr = 2e-5\n").unwrap();
    let base = RunConfig::from_toml_str(EXAMPLE).unwrap();
    let c = RunConfig::load(&stage, &["batch.size=2".into()]).unwrap();
    assert_eq!((c.run.seed, c.optim.lr, c.batch.size), (77, 2e-5, 2));
    // The base's `run.steps = 300` survives inside a table the stage names too.
    assert_eq!(c.run.steps, 300);
    let expected =
        base.with_overrides(&["run.seed=77".into(), "optim.lr=2e-5".into(), "batch.size=2".into()]);
    assert_eq!(c, expected.unwrap());
}

#[test]
fn extends_refuses_cycles_missing_bases_and_non_strings() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a.toml"), dir.path().join("b.toml"));
    std::fs::write(&a, "extends = \"./b.toml\"\n").unwrap();
    std::fs::write(&b, "extends = \"a.toml\"\n").unwrap();
    match RunConfig::load(&a, &[]) {
        Err(TrainError::ConfigFile { reason, .. }) => assert!(reason.contains("cycle"), "{reason}"),
        other => panic!("expected a cycle to be refused, got {other:?}"),
    }
    // A chain without a cycle, one file longer than allowed: f0 → f1 → … → f16.
    for i in 0..MAX_EXTENDS_DEPTH {
        std::fs::write(dir.path().join(format!("f{i}.toml")), format!("extends = \"f{}.toml\"\n", i + 1))
            .unwrap();
    }
    std::fs::write(dir.path().join(format!("f{MAX_EXTENDS_DEPTH}.toml")), EXAMPLE).unwrap();
    match RunConfig::load(&dir.path().join("f0.toml"), &[]) {
        Err(TrainError::ConfigFile { reason, .. }) => {
            assert!(reason.contains("deeper") && !reason.contains("cycle"), "{reason}")
        }
        other => panic!("expected a too-deep chain to be refused, got {other:?}"),
    }
    // Sixteen files, f0 → … → f15, load.
    std::fs::write(dir.path().join(format!("f{}.toml", MAX_EXTENDS_DEPTH - 1)), EXAMPLE).unwrap();
    assert!(RunConfig::load(&dir.path().join("f0.toml"), &[]).is_ok());
    std::fs::write(&b, "extends = \"gone.toml\"\n").unwrap();
    match RunConfig::load(&a, &[]) {
        Err(TrainError::Io { path, .. }) => assert!(path.ends_with("gone.toml"), "{}", path.display()),
        other => panic!("expected the missing base to be named, got {other:?}"),
    }
    std::fs::write(&a, "extends = 3\n").unwrap();
    match RunConfig::load(&a, &[]) {
        Err(TrainError::ConfigFile { path, reason }) => {
            assert_eq!(path, a);
            assert!(reason.contains("extends"), "{reason}");
        }
        other => panic!("expected a non-string extends to be refused, got {other:?}"),
    }
}

#[test]
fn the_example_configs_of_the_repository_parse() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
    let mut n = 0;
    let files = std::fs::read_dir(&dir)
        .unwrap()
        .chain(std::fs::read_dir(dir.join("curriculum")).unwrap())
        .map(|e| e.unwrap().path());
    for path in files {
        if path.extension().is_some_and(|e| e == "toml") {
            RunConfig::load(&path, &[]).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            n += 1;
        }
    }
    assert!(n >= 3, "configs/*.toml");
}

#[test]
fn schedules_decay_as_documented() {
    let mut c = RunConfig::from_toml_str(EXAMPLE).unwrap();
    c.optim.schedule = "step".into();
    c.optim.step_every = 100;
    assert_eq!(c.learning_rate(0), 1e-4);
    assert_eq!(c.learning_rate(99), 1e-4);
    assert!((c.learning_rate(100) - 5e-5).abs() < 1e-18);
    assert!((c.learning_rate(250) - 2.5e-5).abs() < 1e-18);
    c.optim.schedule = "cosine".into();
    assert!((c.learning_rate(0) - 1e-4).abs() < 1e-18);
    assert!((c.learning_rate(300) - 1e-6).abs() < 1e-12);
    assert!(c.learning_rate(150) < 1e-4 && c.learning_rate(150) > 1e-6);
    // Held, then the whole cosine over the last 100 of the 300 steps.
    c.optim.decay_start = 200;
    c.validate().unwrap();
    assert_eq!(c.learning_rate(150), 1e-4);
    assert_eq!(c.learning_rate(200), 1e-4);
    let mid = 1e-6 + (1e-4 - 1e-6) * 0.5;
    assert!((c.learning_rate(250) - mid).abs() < 1e-12, "{}", c.learning_rate(250));
    assert!((c.learning_rate(300) - 1e-6).abs() < 1e-12);
    c.optim.decay_start = 300;
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("optim.decay_start") && e.contains("no step"), "{e}");
    // Refused where it would do nothing, rather than ignored.
    c.optim.decay_start = 200;
    c.optim.schedule = "step".into();
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("optim.decay_start") && e.contains("cosine"), "{e}");
    // A linear warm-up scales whatever the schedule gives, and only its own steps.
    c.optim.schedule = "cosine".into();
    c.optim.warmup_steps = 50;
    c.validate().unwrap();
    assert!((c.learning_rate(0) - 1e-4 / 50.0).abs() < 1e-18);
    assert!((c.learning_rate(24) - 1e-4 / 2.0).abs() < 1e-18);
    assert_eq!(c.learning_rate(49), 1e-4);
    assert_eq!(c.learning_rate(150), 1e-4);
    assert!((c.learning_rate(250) - mid).abs() < 1e-12);
    c.optim.warmup_steps = 201;
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("optim.warmup_steps") && e.contains("decay starts"), "{e}");
    c.optim.decay_start = 0;
    c.optim.warmup_steps = 300;
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("optim.warmup_steps") && e.contains("after the warm-up"), "{e}");
}
