"""Tests of the Python package (run by crates/stereodnn/tests/python.rs, with STEREODNN_BIN set
to the CLI built beside it, so the package is compared with the binary)."""

import json
import os
import pathlib
import subprocess
import threading
import time

import numpy as np
import pytest

import stereodnn

REPO = pathlib.Path(__file__).resolve().parents[2]
ALOE = REPO / "fixtures" / "aloe"


def cli():
    path = os.environ.get("STEREODNN_BIN")
    if not path:
        pytest.fail("STEREODNN_BIN is not set: run these tests through `cargo test -p stereodnn --test python`")
    return path


@pytest.fixture(scope="module")
def aloe():
    return stereodnn.read_image(ALOE / "left.png"), stereodnn.read_image(ALOE / "right.png")


@pytest.fixture(scope="module")
def tiny():
    return stereodnn.Model("tiny-synth-v6")


def read_pfm(path):
    with open(path, "rb") as f:
        assert f.readline().strip() == b"Pf"
        w, h = map(int, f.readline().split())
        scale = float(f.readline())
        data = np.frombuffer(f.read(), dtype="<f4" if scale < 0 else ">f4").reshape(h, w)
    return np.flipud(data)


def test_default_model_on_aloe_equals_the_cli_bit_for_bit(aloe, tmp_path):
    out = tmp_path / "cli"
    subprocess.run(
        [cli(), "infer", "--left", ALOE / "left.png", "--right", ALOE / "right.png", "--max-disp", "64", "--out", out],
        check=True,
        capture_output=True,
    )
    expected = read_pfm(out / "disparity.pfm")
    got = stereodnn.Model().infer(*aloe, max_disp=64)
    assert got.dtype == np.float32 and got.shape == expected.shape == (277, 320)
    # The PFM writes +inf where there is no disparity, the package NaN.
    np.testing.assert_array_equal(np.where(np.isnan(got), np.inf, got), expected)
    # The same D1 as the demo's, through the package's own scoring.
    gt = stereodnn.read_disparity(ALOE / "gt_disp.png")
    demo = json.loads(subprocess.run([cli(), "demo", "--json", "--out", tmp_path / "demo"], check=True,
                                     capture_output=True, text=True).stdout)
    d1 = stereodnn.score(got, gt)["summary"]["all"]["d1_all_pct"]
    assert d1 == pytest.approx(demo["d1_all_pct"], abs=1e-9)


def test_default_max_disparity_is_picked_as_the_cli_picks_it(tiny, aloe, tmp_path):
    out = tmp_path / "cli"
    subprocess.run(
        [cli(), "infer", "--model", "tiny-synth-v6", "--refine", "none", "--left", ALOE / "left.png",
         "--right", ALOE / "right.png", "--out", out],
        check=True,
        capture_output=True,
    )
    got = tiny.infer(*aloe, refine="none")
    np.testing.assert_array_equal(np.where(np.isnan(got), np.inf, got), read_pfm(out / "disparity.pfm"))


def test_dtype_and_shape_variants_give_the_same_map(tiny, aloe):
    left, right = aloe
    as_u8 = lambda a: np.round(a * 255).astype(np.uint8)  # exact: the PNG is 8-bit
    reference = tiny.infer(left, right, max_disp=64)
    variants = [
        (as_u8(left), as_u8(right)),
        (np.ascontiguousarray(left[:, ::-1][:, ::-1]), right),  # a strided view
        (np.dstack([as_u8(left), np.full(left.shape[:2], 255, np.uint8)]), as_u8(right)),  # RGBA
        ((as_u8(left).astype(np.uint16) * 257), as_u8(right)),  # 16-bit levels
    ]
    for l, r in variants:
        np.testing.assert_array_equal(tiny.infer(l, r, max_disp=64), reference)
    grey_l, grey_r = left.mean(axis=2).astype(np.float32), right.mean(axis=2).astype(np.float32)
    np.testing.assert_array_equal(
        tiny.infer(grey_l, grey_r, max_disp=64),
        tiny.infer(np.dstack([grey_l] * 3), np.dstack([grey_r] * 3), max_disp=64),
    )


def test_confidence_comes_with_the_same_map(tiny, aloe):
    plain = tiny.infer(*aloe, max_disp=64)
    disp, conf = tiny.infer(*aloe, max_disp=64, return_confidence=True)
    np.testing.assert_array_equal(disp, plain)
    assert conf.dtype == np.float32 and conf.shape == disp.shape
    assert np.all((conf >= 0) & (conf <= 1 + 1e-6)) and conf.mean() > 0.3
    half, half_conf = tiny.infer(*aloe, max_disp=64, scale=0.5, return_confidence=True)
    assert half.shape == half_conf.shape == disp.shape


@pytest.mark.parametrize(
    "call, error, message",
    [
        (lambda m, l, r: m.infer(l.astype(np.float64), r), TypeError, "dtype float64"),
        (lambda m, l, r: m.infer([[0.5]], r), TypeError, "expected a numpy array"),
        (lambda m, l, r: m.infer(l[None], r), ValueError, "is not an image"),
        (lambda m, l, r: m.infer(l[:, :300], r), ValueError, "sizes differ (300×277 vs 320×277)"),
        (lambda m, l, r: m.infer(l * 255, r), ValueError, "must lie in [0, 1]"),
        (lambda m, l, r: m.infer(l, r, max_disp=63), ValueError, "max disparity 63 px must be an even number"),
        (lambda m, l, r: m.infer(l, r, max_disp=400), ValueError, "larger than the image width"),
        (lambda m, l, r: m.infer(l, r, refine="mean"), ValueError, "refine=\"mean\""),
        (lambda m, l, r: m.infer(l, r, readout="full", peak_radius_px=3), ValueError, "applies to readout=\"peak\""),
        (lambda m, l, r: m.infer(l, r, scale=0), ValueError, "scale=0"),
    ],
)
def test_bad_input_raises(tiny, aloe, call, error, message):
    with pytest.raises(error) as info:
        call(tiny, *aloe)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_missing_and_corrupt_weights_raise(tmp_path):
    with pytest.raises(ValueError, match="neither a bundled model"):
        stereodnn.Model(tmp_path / "missing.safetensors")
    corrupt = tmp_path / "corrupt.safetensors"
    corrupt.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json at all")
    with pytest.raises(ValueError, match="corrupt.safetensors"):
        stereodnn.Model(corrupt)
    with pytest.raises(OSError):
        stereodnn.read_image(tmp_path / "missing.png")


def test_model_properties():
    m = stereodnn.Model()
    assert (m.name, m.preset, m.max_disparity) == ("small-cameras-v23", "small", 128)
    assert stereodnn.Model("tiny-synth-v6").preset == "tiny"
    assert set(stereodnn.bundled_models()) >= {"small-cameras-v23", "small-synth-v22", "tiny-synth-v6"}


def test_depth_point_cloud_and_files_round_trip(aloe, tmp_path):
    disp = np.array([[10.0, np.nan], [20.0, 40.0]], dtype=np.float32)
    depth = stereodnn.depth_from_disparity(disp, focal_px=100.0, baseline_m=0.5, doffs_px=10.0)
    np.testing.assert_allclose(depth, [[2.5, np.nan], [50 / 30, 1.0]], rtol=1e-6)
    points, colors = stereodnn.point_cloud(disp, focal_px=100.0, baseline_m=0.5, cx_px=0.0, cy_px=0.0)
    assert points.shape == (3, 3) and colors.shape == (3, 3) and colors.dtype == np.uint8
    np.testing.assert_allclose(points[2], [1 * 0.5 * 100 / 40 / 100, 1 * 0.5 * 100 / 40 / 100, 1.25], rtol=1e-6)
    with pytest.raises(ValueError, match="baseline"):
        stereodnn.depth_from_disparity(disp, focal_px=100.0, baseline_m=0.0)
    for write, name in [(stereodnn.write_pfm, "d.pfm"), (stereodnn.write_kitti_png, "d.png")]:
        write(tmp_path / name, disp)
        back = stereodnn.read_disparity(tmp_path / name)
        np.testing.assert_allclose(back, disp, atol=1 / 256)
        assert np.isnan(back[0, 1])


def test_score_matches_the_cli(aloe, tmp_path):
    pred_path = tmp_path / "pred.pfm"
    pred = stereodnn.Model("tiny-synth-v6").infer(*aloe, max_disp=64, refine="none")
    stereodnn.write_pfm(pred_path, pred)
    report = json.loads(subprocess.run(
        [cli(), "score", "--pred", pred_path, "--gt", ALOE / "gt_disp.png", "--json"],
        check=True, capture_output=True, text=True).stdout)
    got = stereodnn.score(pred, stereodnn.read_disparity(ALOE / "gt_disp.png"))
    assert got["summary"] == report["summary"] and got["counts"]["all"] == report["counts"]["all"]


def test_the_gil_is_released_while_the_network_runs(aloe):
    """Not a timing assertion: another Python thread must make progress during a call."""
    model = stereodnn.Model("tiny-synth-v6")
    ticks, done = [], threading.Event()

    def ticker():
        while not done.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.001)

    t = threading.Thread(target=ticker)
    start = time.perf_counter()
    t.start()
    model.infer(*aloe, max_disp=64)
    end = time.perf_counter()
    done.set()
    t.join()
    inside = [x for x in ticks if start < x < end]
    assert len(inside) >= 5, f"the ticker ran {len(inside)} times during a {end - start:.2f} s call"
