"""Arrays are converted exactly as files are: a path and its decoded samples, in any supported
dtype and layout, give the same keypoints and a bit-equal homography."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

import xpoint
from conftest import INFRARED, VISIBLE, VISIBLE_WARPED
from pngio import read_png, write_png


@pytest.fixture(scope="module")
def pipeline() -> xpoint.Pipeline:
    return xpoint.Pipeline()


@pytest.fixture(scope="module")
def by_path(pipeline: xpoint.Pipeline) -> xpoint.Registration:
    reg = pipeline.register(VISIBLE, VISIBLE_WARPED)
    assert reg.H is not None
    return reg


@pytest.fixture(scope="module")
def samples() -> tuple:
    return read_png(VISIBLE), read_png(VISIBLE_WARPED)


def assert_same(reg: xpoint.Registration, want: xpoint.Registration) -> None:
    assert reg.H is not None and want.H is not None
    assert np.array_equal(reg.H, want.H)
    assert np.array_equal(reg.matches, want.matches)
    assert np.array_equal(reg.inliers, want.inliers)


def test_load_image_is_the_8_bit_samples_over_255(samples) -> None:
    loaded = xpoint.load_image(VISIBLE)
    assert loaded.dtype == np.float32 and loaded.shape == samples[0].shape
    assert np.array_equal(loaded, samples[0].astype(np.float32) / np.float32(255))


def test_uint8_arrays_equal_paths(pipeline, by_path, samples) -> None:
    a, b = samples
    assert a.dtype == np.uint8 and a.ndim == 2
    assert_same(pipeline.register(a, b), by_path)


def test_float32_arrays_equal_paths(pipeline, by_path) -> None:
    a, b = xpoint.load_image(VISIBLE), xpoint.load_image(VISIBLE_WARPED)
    assert_same(pipeline.register(a, b), by_path)


def test_uint16_arrays_and_files_equal_8_bit(pipeline, by_path, samples, tmp_path: Path) -> None:
    """16-bit samples v * 257 are the 8-bit v at full precision: the same image."""
    wide = [s.astype(np.uint16) * np.uint16(257) for s in samples]
    files = [tmp_path / "a16.png", tmp_path / "b16.png"]
    for f, s in zip(files, wide):
        write_png(f, s)
        assert np.array_equal(read_png(f), s)
    assert_same(pipeline.register(*wide), by_path)
    assert_same(pipeline.register(*files), by_path)


def test_rgb_arrays_equal_rgb_files(pipeline, samples, tmp_path: Path) -> None:
    rgb = [np.stack([s, s // 2, 255 - s], axis=-1) for s in samples]
    files = [tmp_path / "a.png", tmp_path / "b.png"]
    for f, s in zip(files, rgb):
        write_png(f, s)
    assert xpoint.load_image(files[0]).shape == rgb[0].shape
    by_file = pipeline.register(*files)
    assert by_file.H is not None
    assert_same(pipeline.register(*rgb), by_file)
    as_float = [xpoint.load_image(f) for f in files]
    assert_same(pipeline.register(*as_float), by_file)


def test_strided_arrays_equal_contiguous(pipeline, by_path, samples) -> None:
    a, b = samples
    a_fortran = np.asfortranarray(a)
    b_view = np.ascontiguousarray(b[:, ::-1])[:, ::-1]
    assert not a_fortran.flags.c_contiguous and not b_view.flags.c_contiguous
    assert_same(pipeline.register(a_fortran, b_view), by_path)


def test_path_like_and_str_agree(pipeline, by_path) -> None:
    assert_same(pipeline.register(str(VISIBLE), str(VISIBLE_WARPED)), by_path)


def test_detect_array_equals_path(pipeline, samples) -> None:
    kp_path, desc_path = xpoint.detect(VISIBLE)
    kp_array, desc_array = xpoint.detect(samples[0])
    assert np.array_equal(kp_path, kp_array, equal_nan=True)
    assert np.array_equal(desc_path, desc_array)
    kp_pipe, desc_pipe = pipeline.detect(VISIBLE)
    assert np.array_equal(kp_path, kp_pipe, equal_nan=True)
    assert np.array_equal(desc_path, desc_pipe)
    assert kp_path.shape[1] == 5 and len(kp_path) == len(desc_path) > 0


def test_images_of_different_sizes_register(pipeline, samples) -> None:
    a, b = samples
    reg = pipeline.register(a[32:-32, 40:-40], b)
    assert reg.H is None or reg.H.shape == (3, 3)
    assert len(reg.keypoints[0]) > 0


def test_a_pipeline_registers_many_pairs(pipeline, by_path) -> None:
    for _ in range(2):
        assert_same(pipeline.register(VISIBLE, VISIBLE_WARPED), by_path)
    other = pipeline.register(INFRARED, VISIBLE)
    assert other.H is None or other.H.shape == (3, 3)


def test_registration_releases_the_gil(pipeline) -> None:
    """Another Python thread runs while a registration is in flight."""
    ticks = [0]
    stop = threading.Event()

    def tick() -> None:
        while not stop.is_set():
            ticks[0] += 1
            time.sleep(0.001)

    thread = threading.Thread(target=tick)
    thread.start()
    try:
        time.sleep(0.05)
        before = ticks[0]
        pipeline.register(VISIBLE, VISIBLE_WARPED)
        during = ticks[0] - before
    finally:
        stop.set()
        thread.join()
    assert during >= 10, f"the other thread ticked {during} times during the registration"
