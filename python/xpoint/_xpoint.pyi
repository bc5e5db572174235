"""Type stubs of the native module; the documented API is :mod:`xpoint`."""

from os import PathLike
from typing import Any, Dict, List, Optional, Tuple, Union

import numpy as np
import numpy.typing as npt

_Path = Union[str, "PathLike[str]"]
_Image = Union[_Path, npt.NDArray[Any]]

__version__: str

class Pipeline:
    def __init__(
        self,
        config_path: Optional[_Path] = None,
        config_text: Optional[str] = None,
        weights: Optional[_Path] = None,
    ) -> None: ...
    def register(self, first: _Image, second: _Image) -> Dict[str, Any]: ...
    def detect(
        self, image: _Image, thermal: bool = False
    ) -> Tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]: ...
    @property
    def config_yaml(self) -> str: ...

def detect(
    image: _Image,
    config_path: Optional[_Path] = None,
    config_text: Optional[str] = None,
    weights: Optional[_Path] = None,
    thermal: bool = False,
) -> Tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]: ...
def components() -> List[Tuple[str, str, str, str]]: ...
def load_image(path: _Path) -> npt.NDArray[np.float32]: ...
