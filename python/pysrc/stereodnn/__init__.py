"""Depth from a rectified stereo pair with the networks of Smolyanskiy, Kamenev & Birchfield
(CVPR-W 2018), on the stereodnn runtime: numpy in, numpy out, no deep-learning framework.

>>> import stereodnn
>>> model = stereodnn.Model()                      # the embedded default
>>> left = stereodnn.read_image("left.png")        # or any H×W×3 uint8 / float32 array
>>> right = stereodnn.read_image("right.png")
>>> disparity = model.infer(left, right)           # float32 H×W, pixels, NaN where none
>>> depth_m = stereodnn.depth_from_disparity(disparity, focal_px=721.5, baseline_m=0.54)

Disparity follows ``left(x, y) ≈ right(x − d, y)``. Bad input raises ``TypeError`` (dtype) or
``ValueError`` (shape, sizes, settings, weights) with the command line's one-line message;
unreadable or unwritable files raise ``OSError``.
"""

from ._native import (
    Model,
    __version__,
    bundled_models,
    depth_from_disparity,
    point_cloud,
    read_disparity,
    read_image,
    score,
    write_kitti_png,
    write_pfm,
)

__all__ = [
    "Model",
    "__version__",
    "bundled_models",
    "depth_from_disparity",
    "point_cloud",
    "read_disparity",
    "read_image",
    "score",
    "write_kitti_png",
    "write_pfm",
]
