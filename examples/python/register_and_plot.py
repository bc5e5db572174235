"""Registers a shipped image pair with the xpoint Python package and draws the matches.

    pip install ./python matplotlib
    python examples/python/register_and_plot.py                 # the README's pair, in a window
    python examples/python/register_and_plot.py --out matches.png
    python examples/python/register_and_plot.py A.png B.png --config configs/rift2-ransac.yaml

Inlier matches are drawn in green, the other putative matches in faint red.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Optional

import numpy as np

import xpoint

PAIR = Path(__file__).resolve().parents[2] / "data" / "infrared-optical"


def side_by_side(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The two images next to each other, as RGB, the shorter one padded below."""
    rgb = [np.repeat(x[..., None], 3, axis=-1) if x.ndim == 2 else x for x in (a, b)]
    height = max(x.shape[0] for x in rgb)
    padded = [np.pad(x, ((0, height - x.shape[0]), (0, 0), (0, 0))) for x in rgb]
    canvas: np.ndarray = np.clip(np.concatenate(padded, axis=1), 0.0, 1.0)
    return canvas


def plot(first: Path, second: Path, config: Optional[str], out: Optional[Path]) -> None:
    # Imported here: the package itself does not need matplotlib.
    import matplotlib.pyplot as plt

    reg = xpoint.register(first, second, config=config)
    a, b = xpoint.load_image(first), xpoint.load_image(second)
    canvas = side_by_side(a, b)
    fig, ax = plt.subplots(figsize=(12, 12 * canvas.shape[0] / canvas.shape[1] + 0.6))
    ax.imshow(canvas)
    ka, kb = reg.keypoints
    offset = a.shape[1]
    for keep, colour, alpha in [(False, "red", 0.15), (True, "lime", 1.0)]:
        pairs = reg.matches[reg.inliers == keep]
        xs = np.stack([ka[pairs[:, 0], 0], kb[pairs[:, 1], 0] + offset])
        ys = np.stack([ka[pairs[:, 0], 1], kb[pairs[:, 1], 1]])
        ax.plot(xs, ys, color=colour, alpha=alpha, linewidth=0.6)
    found = "no homography: " + str(reg.reason) if reg.H is None else "homography found"
    ax.set_title(
        f"{first.name} -> {second.name}: {reg.num_matches} matches, "
        f"{reg.num_inliers} inliers; {found}"
    )
    ax.set_axis_off()
    fig.tight_layout()
    if out is None:
        plt.show()
    else:
        fig.savefig(out, dpi=100)
        print(f"wrote {out}")
    if reg.H is not None:
        print("H =\n" + np.array2string(reg.H, precision=6))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("first", nargs="?", type=Path, default=PAIR / "infrared.jpg")
    parser.add_argument("second", nargs="?", type=Path, default=PAIR / "optical.jpg")
    parser.add_argument("--config", help="YAML config (default: the embedded pipeline)")
    parser.add_argument("--out", type=Path, help="save the figure here instead of showing it")
    args = parser.parse_args()
    plot(args.first, args.second, args.config, args.out)


if __name__ == "__main__":
    main()
