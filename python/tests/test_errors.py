"""Bad inputs raise Python exceptions carrying the CLI's messages, never a crash."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import xpoint
from conftest import CONFIGS, VISIBLE, VISIBLE_WARPED, WEIGHTS


def test_missing_image_is_file_not_found(cli, tmp_path: Path) -> None:
    missing = tmp_path / "nope.png"
    with pytest.raises(FileNotFoundError) as caught:
        xpoint.register(missing, VISIBLE)
    assert isinstance(caught.value, xpoint.MissingFileError)
    assert isinstance(caught.value, xpoint.Error)
    message = cli.error("register", missing, VISIBLE, "--out", tmp_path / "out")
    assert str(caught.value) == message
    with pytest.raises(xpoint.MissingFileError):
        xpoint.detect(missing)
    with pytest.raises(xpoint.MissingFileError):
        xpoint.load_image(missing)


def test_corrupt_image_is_an_input_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\nnot really")
    with pytest.raises(xpoint.InputError, match="bad.png"):
        xpoint.register(bad, VISIBLE)


@pytest.mark.parametrize("dtype", [np.float64, np.int32, np.int8, np.bool_])
def test_unsupported_dtype_is_a_value_error(dtype) -> None:
    with pytest.raises(ValueError, match="dtype"):
        xpoint.detect(np.zeros((32, 32), dtype=dtype))


@pytest.mark.parametrize(
    "shape", [(2, 32, 32, 3), (32, 32, 4), (32, 32, 1), (32,), (0, 32), (32, 0, 3)]
)
def test_bad_shapes_are_value_errors(shape) -> None:
    with pytest.raises(ValueError) as caught:
        xpoint.detect(np.zeros(shape, dtype=np.uint8))
    assert isinstance(caught.value, xpoint.InputError)


def test_non_finite_pixels_are_value_errors() -> None:
    image = np.full((32, 32), 0.5, dtype=np.float32)
    image[3, 4] = np.nan
    with pytest.raises(xpoint.InputError, match="non-finite"):
        xpoint.detect(image)


@pytest.mark.parametrize("image", [42, None, [[0, 1], [1, 0]], b"a.png"])
def test_other_types_are_type_errors(image) -> None:
    with pytest.raises(TypeError):
        xpoint.register(image, VISIBLE)


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_unknown_config_key_carries_the_cli_message(cli, tmp_path: Path) -> None:
    config = write(tmp_path / "bad.yaml", "infer:\n  matcher: { type: mnn, metrc: l2 }\n")
    with pytest.raises(xpoint.ConfigError) as caught:
        xpoint.Pipeline(config)
    assert isinstance(caught.value, ValueError)
    assert str(caught.value) == cli.error("validate-config", config)
    with pytest.raises(xpoint.ConfigError, match="metrc") as by_dict:
        xpoint.Pipeline({"infer": {"matcher": {"type": "mnn", "metrc": "l2"}}})
    assert str(by_dict.value) == str(caught.value).replace(str(config), "<dict>")


def test_unknown_section_is_a_config_error() -> None:
    with pytest.raises(xpoint.ConfigError, match="infr"):
        xpoint.register(VISIBLE, VISIBLE_WARPED, config={"infr": {}})


def test_unknown_component_type_names_the_choices(cli, tmp_path: Path) -> None:
    config = write(tmp_path / "flann.yaml", "infer:\n  matcher: { type: flann }\n")
    with pytest.raises(xpoint.ConfigError) as caught:
        xpoint.detect(VISIBLE, config=config)
    assert "unknown matcher type `flann`" in str(caught.value)
    assert "valid matcher types: mnn" in str(caught.value)
    assert str(caught.value) == cli.error("validate-config", config)
    with pytest.raises(ValueError, match="flann"):
        xpoint.Pipeline({"infer": {"matcher": {"type": "flann"}}})


def test_wrong_value_type_is_a_config_error() -> None:
    with pytest.raises(xpoint.ConfigError, match="npt"):
        xpoint.Pipeline({"infer": {"detector": {"type": "rift2", "npt": "many"}}})
    with pytest.raises(xpoint.ConfigError):
        xpoint.Pipeline({"infer": {"rejector": {"type": "magsac", "threshold": float("nan")}}})


def test_missing_config_file_is_file_not_found(cli, tmp_path: Path) -> None:
    missing = tmp_path / "none.yaml"
    with pytest.raises(xpoint.MissingFileError) as caught:
        xpoint.Pipeline(missing)
    assert str(caught.value) == cli.error("validate-config", missing)


def test_config_of_another_type_is_a_type_error() -> None:
    with pytest.raises(TypeError):
        xpoint.Pipeline(5)  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        xpoint.Pipeline({"infer": {"detector": {"type": "rift2", "npt": object()}}})


def test_weights_for_a_classical_detector_are_refused(cli, tmp_path: Path) -> None:
    weights = WEIGHTS / "xpoint-visir.safetensors"
    with pytest.raises(xpoint.ConfigError, match="type: learned") as caught:
        xpoint.Pipeline(weights=weights)
    message = cli.error("register", VISIBLE, VISIBLE, "--out", tmp_path, "--weights", weights)
    assert str(caught.value).split(": ", 1)[1] == message.split(": ", 1)[1]


def test_missing_weights_file_is_file_not_found(tmp_path: Path) -> None:
    with pytest.raises(xpoint.MissingFileError, match="nope.safetensors"):
        xpoint.Pipeline(CONFIGS / "xpoint-visir.yaml", weights=tmp_path / "nope.safetensors")
