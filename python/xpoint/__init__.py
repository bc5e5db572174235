"""xpoint: multispectral image registration.

Finds repeatable keypoints in two images of one scene taken in different bands (visible and
thermal, near-infrared, SAR), matches them across the spectral gap, rejects outliers and
estimates the homography that maps the pixels of the first image to those of the second.

>>> import xpoint
>>> reg = xpoint.register("infrared.jpg", "optical.jpg")
>>> reg.H                      # 3x3 float64, or None with reg.reason
>>> keypoints, descriptors = xpoint.detect("infrared.jpg")

Images are paths (``str`` or ``os.PathLike``; PNG, JPEG, BMP or TIFF) or numpy arrays of
dtype ``uint8``, ``uint16`` or ``float32``, shaped ``(H, W)`` (gray) or ``(H, W, 3)`` (RGB).
Arrays are converted as the command line converts the decoded samples of a file: 8-bit
values are divided by 255, 16-bit ones by 65535, float32 values are used as given (the
library expects them in [0, 1]); so a file and its decoded pixels give the same result.

Configs are paths to a YAML file or a ``dict`` of the same shape (see ``configs/`` and
``xpoint list --examples``); ``None`` is the embedded default pipeline (RIFT2 keypoints,
mutual nearest neighbours, MAGSAC++), as ``xpoint register`` runs without ``--config``.
Relative paths in a config file resolve against the file's folder; in a dict, against the
working folder. ``weights`` points a ``type: learned`` detector at its weights, as
``--weights`` does.

The work runs with the GIL released, so a :class:`Pipeline` may be shared by threads.
Failures raise the exceptions of :mod:`xpoint.errors`.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from typing import Any, Dict, List, Mapping, NamedTuple, Optional, Tuple, Union

import numpy as np
import numpy.typing as npt

from . import _xpoint
from .errors import ConfigError, Error, InputError, MissingFileError

__all__ = [
    "Component",
    "ConfigError",
    "Error",
    "InputError",
    "MissingFileError",
    "Pipeline",
    "Registration",
    "components",
    "detect",
    "load_image",
    "register",
]

__version__: str = _xpoint.__version__

PathLike = Union[str, "os.PathLike[str]"]
"""A file path."""
ImageLike = Union[PathLike, npt.NDArray[Any]]
"""An image: a file path, or a uint8, uint16 or float32 array of shape (H, W) or (H, W, 3)."""
ConfigLike = Union[PathLike, Mapping[str, Any], None]
"""A config: a YAML file, a dict of the same shape, or None for the default pipeline."""


@dataclass(frozen=True, eq=False)
class Registration:
    """The result of registering a first image onto a second.

    Attributes:
        H: The 3x3 ``float64`` homography mapping pixels ``(x, y, 1)`` of the first image to
            pixels of the second, or ``None`` when none was found (see ``reason``).
        matches: ``(M, 2)`` ``int64`` putative matches, each a row index into
            ``keypoints[0]`` and one into ``keypoints[1]``.
        distances: ``(M,)`` ``float32`` descriptor distance of each match.
        inliers: ``(M,)`` ``bool``, true for the matches the robust estimate kept.
        reason: Why no homography was found, or ``None``.
        keypoints: The keypoints of the first and second image, each ``(N, 5)`` ``float32``
            as :func:`detect` returns them.
        timings: Wall time of each stage in milliseconds: ``detect_ms``, ``match_ms``,
            ``estimate_ms``.
    """

    H: Optional[npt.NDArray[np.float64]]
    matches: npt.NDArray[np.int64]
    distances: npt.NDArray[np.float32]
    inliers: npt.NDArray[np.bool_]
    reason: Optional[str]
    keypoints: Tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]
    timings: Dict[str, float]

    @property
    def num_matches(self) -> int:
        """The number of putative matches (``matches`` in the CLI's homography.json)."""
        return int(self.matches.shape[0])

    @property
    def num_inliers(self) -> int:
        """The number of inlier matches (``inliers`` in the CLI's homography.json)."""
        return int(np.count_nonzero(self.inliers))


class Component(NamedTuple):
    """One registered component, as ``xpoint list --examples`` prints it.

    Attributes:
        kind: The slot it fills: ``detector``, ``acceptance``, ``encoder``,
            ``interest-point head``, ``descriptor head``, ``homography head``, ``matcher`` or
            ``outlier rejector``.
        name: The ``type`` that names it in a config.
        description: One line on what it is.
        example: A complete YAML mapping for the slot, ``type`` included.
    """

    kind: str
    name: str
    description: str
    example: str


class Pipeline:
    """A registration pipeline built once from a config, for registering many pairs.

    Args:
        config: A YAML file, a dict of the same shape, or ``None`` for the embedded default
            pipeline.
        weights: Weights (safetensors, or a reference ``.pth``) of a ``type: learned``
            detector, as the CLI's ``--weights``; relative to the working folder.

    Raises:
        ConfigError: The config does not parse or validate, or ``weights`` is given for a
            detector that takes none.
        MissingFileError: The config or weights file does not exist.
    """

    def __init__(self, config: ConfigLike = None, weights: Optional[PathLike] = None) -> None:
        self._native = _xpoint.Pipeline(*_config_args(config), weights=_path(weights))

    def register(self, first: ImageLike, second: ImageLike) -> Registration:
        """Registers ``first`` onto ``second`` (the images may differ in size).

        Returns:
            The :class:`Registration`; ``H`` is ``None``, with ``reason``, when no homography
            was found, which is not an error.

        Raises:
            MissingFileError: An image file does not exist.
            InputError: An image does not decode, or an array is unusable.
            TypeError: An image is neither a path nor a numpy array.
        """
        return Registration(**self._native.register(_image(first), _image(second)))

    def detect(
        self, image: ImageLike, thermal: bool = False
    ) -> Tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
        """Keypoints and descriptors of one image by this pipeline's detector.

        See :func:`detect` for the arrays returned and for ``thermal``.
        """
        return self._native.detect(_image(image), thermal=thermal)

    @property
    def config_yaml(self) -> str:
        """The resolved config with every default filled in, as YAML (what
        ``xpoint register`` writes to ``config.yaml``)."""
        return self._native.config_yaml


def register(
    first: ImageLike,
    second: ImageLike,
    config: ConfigLike = None,
    weights: Optional[PathLike] = None,
) -> Registration:
    """Registers ``first`` onto ``second``, as ``xpoint register FIRST SECOND``.

    Builds a :class:`Pipeline` for the call; build one yourself to register many pairs.
    Arguments and exceptions are those of :class:`Pipeline` and :meth:`Pipeline.register`.
    """
    return Pipeline(config, weights).register(first, second)


def detect(
    image: ImageLike,
    config: ConfigLike = None,
    weights: Optional[PathLike] = None,
    thermal: bool = False,
) -> Tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """Keypoints and descriptors of one image by the config's detector, as ``xpoint detect``.

    ``thermal=True`` takes the image as thermal, as ``xpoint detect --thermal``: a model with an
    encoder per spectrum (``model.multispectral``) then runs its thermal encoder instead of the
    optical one; every other detector treats all images alike and ignores it.

    Returns:
        ``(keypoints, descriptors)``: keypoints ``(N, 5)`` ``float32`` with columns x, y,
        score, scale and angle (degrees in [0, 360)); scale and angle are NaN for detectors
        without them. Descriptors ``(N, D)`` ``float32``, row ``i`` describing keypoint
        ``i``; ``(N, 0)`` for a detector that does not describe.

    Raises:
        The exceptions of :class:`Pipeline` and :meth:`Pipeline.register`.
    """
    return _xpoint.detect(
        _image(image), *_config_args(config), weights=_path(weights), thermal=thermal
    )


def components() -> List[Component]:
    """Every registered component (detectors, matchers, rejectors, encoders, heads, ...),
    sorted by kind and name: what a config's ``type`` keys may name."""
    return [Component(*c) for c in _xpoint.components()]


def load_image(path: PathLike) -> npt.NDArray[np.float32]:
    """An image file as the CLI reads it: ``float32`` in [0, 1], ``(H, W)`` for a gray file
    and ``(H, W, 3)`` for a colour one (alpha dropped). Passing the result to
    :func:`register` gives the same result as passing the path."""
    return _xpoint.load_image(os.fspath(path))


def _path(p: Optional[PathLike]) -> Optional[str]:
    if p is None:
        return None
    if not isinstance(p, (str, os.PathLike)):
        raise TypeError(f"expected a path (str or os.PathLike), not {type(p).__name__}")
    return os.fspath(p)


def _image(image: ImageLike) -> Union[str, npt.NDArray[Any]]:
    if isinstance(image, np.ndarray):
        return image
    if isinstance(image, (str, os.PathLike)):
        return os.fspath(image)
    raise TypeError(
        f"an image is a path (str or os.PathLike) or a numpy array, not {type(image).__name__}"
    )


def _json_value(value: Any) -> Any:
    """What ``json`` cannot write itself: paths as strings, numpy scalars and arrays."""
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"a config value must be YAML data, not {type(value).__name__}")


def _config_args(config: ConfigLike) -> Tuple[Optional[str], Optional[str]]:
    """``(config_path, config_text)`` of the native functions. A dict travels as JSON (which
    is YAML) through the CLI's config loader, so its errors are the CLI's."""
    if config is None:
        return None, None
    if isinstance(config, (str, os.PathLike)):
        return os.fspath(config), None
    if isinstance(config, Mapping):
        try:
            text = json.dumps(config, default=_json_value, allow_nan=False)
        except ValueError as e:
            raise ConfigError(f"config <dict>: {e}") from None
        return None, text
    raise TypeError(f"a config is a path or a dict, not {type(config).__name__}")
