"""The Python API gives what the `xpoint` binary writes, bit for bit, on the shipped pairs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import xpoint
from conftest import (
    CONFIGS,
    INFRARED,
    OPTICAL,
    THERMAL,
    VISIBLE,
    VISIBLE_WARPED,
    WEIGHTS,
)

PAIRS = [
    pytest.param(INFRARED, OPTICAL, id="infrared-optical"),
    pytest.param(VISIBLE, VISIBLE_WARPED, id="visible-warped"),
    pytest.param(THERMAL, VISIBLE, id="thermal-visible"),
]


def assert_same_as_cli(reg: xpoint.Registration, report: dict) -> None:
    """`reg` holds what homography.json says, H bit for bit."""
    if report["H"] is None:
        assert reg.H is None
    else:
        assert reg.H is not None and reg.H.dtype == np.float64 and reg.H.shape == (3, 3)
        assert np.array_equal(reg.H, np.array(report["H"], dtype=np.float64))
    assert reg.num_matches == report["matches"]
    assert reg.num_inliers == report["inliers"]
    assert [len(k) for k in reg.keypoints] == report["keypoints"]
    assert reg.reason == report.get("reason")
    assert set(reg.timings) == set(report["timings_ms"])


@pytest.mark.parametrize("a, b", PAIRS)
def test_default_pipeline_equals_cli(cli, tmp_path: Path, a: Path, b: Path) -> None:
    report = cli.register(a, b, tmp_path)
    assert_same_as_cli(xpoint.register(a, b), report)


def test_readme_pair_registers(cli, tmp_path: Path) -> None:
    """The README's first command finds a homography; so does the API, with inliers marked."""
    reg = xpoint.register(str(INFRARED), str(OPTICAL))
    assert reg.H is not None and reg.reason is None
    assert reg.inliers.dtype == np.bool_ and reg.inliers.shape == (reg.num_matches,)
    assert reg.matches.shape == (reg.num_matches, 2) and reg.matches.dtype == np.int64
    assert reg.matches[:, 0].max() < len(reg.keypoints[0])
    assert reg.matches[:, 1].max() < len(reg.keypoints[1])
    assert reg.distances.shape == (reg.num_matches,)


def test_config_file_equals_cli(cli, tmp_path: Path) -> None:
    config = CONFIGS / "rift2-ransac.yaml"
    report = cli.register(VISIBLE, VISIBLE_WARPED, tmp_path, "--config", config)
    assert_same_as_cli(xpoint.register(VISIBLE, VISIBLE_WARPED, config=config), report)


def test_resolved_config_equals_cli(cli, tmp_path: Path) -> None:
    cli.register(VISIBLE, VISIBLE_WARPED, tmp_path)
    assert xpoint.Pipeline().config_yaml == (tmp_path / "config.yaml").read_text()


def test_dict_config_equals_its_file(tmp_path: Path) -> None:
    """A dict goes through the same loader as the file holding the same YAML."""
    config = {"infer": {"rejector": {"type": "ransac", "threshold": 2.0}}}
    path = tmp_path / "c.yaml"
    path.write_text("infer:\n  rejector: { type: ransac, threshold: 2.0 }\n")
    assert xpoint.Pipeline(config).config_yaml == xpoint.Pipeline(path).config_yaml
    by_dict = xpoint.register(VISIBLE, VISIBLE_WARPED, config=config)
    by_file = xpoint.register(VISIBLE, VISIBLE_WARPED, config=path)
    assert by_dict.H is not None and np.array_equal(by_dict.H, by_file.H)


def test_detect_equals_cli(cli, tmp_path: Path) -> None:
    features = cli.detect(VISIBLE, tmp_path / "f.json")
    keypoints, descriptors = xpoint.detect(VISIBLE)
    assert keypoints.dtype == np.float32 and keypoints.shape == (len(features["keypoints"]), 5)
    for row, k in zip(keypoints, features["keypoints"]):
        want = [k["x"], k["y"], k["score"], k.get("scale", np.nan), k.get("angle", np.nan)]
        assert np.array_equal(row, np.array(want, dtype=np.float32), equal_nan=True)
    assert descriptors.dtype == np.float32
    assert descriptors.shape == (len(keypoints), features["descriptor_dim"])
    assert np.array_equal(descriptors, np.array(features["descriptors"], dtype=np.float32))


def test_learned_pipeline_with_weights_equals_cli(cli, tmp_path: Path) -> None:
    """`weights` points the learned detector at a file as `--weights` does."""
    config = CONFIGS / "xpoint-visir.yaml"
    weights = WEIGHTS / "xpoint-visir.safetensors"
    report = cli.register(
        VISIBLE, VISIBLE_WARPED, tmp_path, "--config", config, "--weights", weights
    )
    reg = xpoint.register(VISIBLE, VISIBLE_WARPED, config=config, weights=weights)
    assert_same_as_cli(reg, report)


MULTISPECTRAL = """
model:
  multispectral: true
  encoder: { type: cnn, channels: [1, 8, 8, 16, 16] }
  heads:
    interest_point: { type: cell65, hidden: 16 }
    descriptor: { type: dense, hidden: 16, dim: 16 }
train: { batch_size: 1, crop: [64, 64], lr: 0.001 }
infer:
  detector: { type: learned }
"""


def _features(f: dict) -> tuple:
    keypoints = np.array([[k["x"], k["y"]] for k in f["keypoints"]], dtype=np.float32)
    return keypoints.reshape(-1, 2), np.array(f["descriptors"], dtype=np.float32)


def test_detect_thermal_runs_the_thermal_encoder_as_the_cli(cli, tmp_path: Path) -> None:
    """`thermal=True` is `detect --thermal`: a model with an encoder per spectrum (trained
    for one step here, so that the two encoders differ) describes through its thermal one."""
    data = tmp_path / "data"
    for modality, image in (("vis", VISIBLE), ("ir", THERMAL)):
        (data / modality).mkdir(parents=True)
        (data / modality / "a.png").write_bytes(image.read_bytes())
    points = [[(i * 37) % 640, (i * 53) % 512] for i in range(80)]
    header = '{"format":"xpoint-labels","version":1,"modalities":["vis","ir"],"config":null}'
    row = json.dumps(
        {"name": "a.png", "width": 640, "height": 512, "shared": True,
         "first": points, "second": points}
    )
    (tmp_path / "labels.jsonl").write_text(header + "\n" + row + "\n")
    config = tmp_path / "config.yaml"
    config.write_text(MULTISPECTRAL)
    done = cli.run(
        "train", "--config", config, "--labels", tmp_path / "labels.jsonl", "--data", data,
        "--out", tmp_path / "run", "--quiet", "--steps", "1",
    )
    assert done.returncode == 0, done.stderr
    weights = tmp_path / "run" / "final.safetensors"
    pipeline = xpoint.Pipeline(config, weights=weights)
    results = {}
    for thermal in (False, True):
        extra = ("--config", config, "--weights", weights) + (("--thermal",) if thermal else ())
        want = _features(cli.detect(THERMAL, tmp_path / f"f{thermal}.json", *extra))
        for got in (
            xpoint.detect(THERMAL, config=config, weights=weights, thermal=thermal),
            pipeline.detect(THERMAL, thermal=thermal),
        ):
            assert np.array_equal(got[0][:, :2], want[0])
            assert np.array_equal(got[1], want[1])
        results[thermal] = want
    optical, thermal = results[False], results[True]
    assert optical[0].shape != thermal[0].shape or not np.array_equal(optical[1], thermal[1])


def test_above_the_working_size_equals_cli(cli, tmp_path: Path) -> None:
    """Images above `infer.max_pixels` are registered and detected shrunk, as the CLI does,
    and answered in their own pixels."""
    config = {"infer": {"max_pixels": 200000}}
    report = cli.register(VISIBLE, VISIBLE_WARPED, tmp_path / "reg", "--max-pixels", 200000)
    assert report["registered_at"] == [[500, 400], [500, 400]]
    assert_same_as_cli(xpoint.register(VISIBLE, VISIBLE_WARPED, config=config), report)
    features = cli.detect(VISIBLE, tmp_path / "f.json", "--max-pixels", 200000)
    keypoints, _ = xpoint.detect(VISIBLE, config=config)
    want = np.array([[k["x"], k["y"]] for k in features["keypoints"]], dtype=np.float32)
    assert np.array_equal(keypoints[:, :2], want)
    assert keypoints[:, 0].max() > 500  # the 640-wide frame, not the 500-wide one
    # An array is shrunk from its floats: the same frame, and itself onto itself is identity.
    pixels = xpoint.load_image(VISIBLE)
    reg = xpoint.register(pixels, pixels, config=config)
    assert reg.H is not None and np.allclose(reg.H, np.eye(3), atol=1e-6)
    with pytest.raises(ValueError, match="max_pixels"):
        xpoint.register(pixels, pixels, config={"infer": {"max_pixels": 200000, "downscale": False}})
