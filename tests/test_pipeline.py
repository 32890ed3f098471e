"""The structure-and-motion pipeline: removal on the known-rotation problem, then bundle adjustment."""

import numpy as np
import pytest

from dualoutlier_jax.pipeline import METHODS, structure_and_motion
from dualoutlier_jax.synthetic import known_rotation_scene

pytest.importorskip("cvxpy")


@pytest.mark.parametrize("method", METHODS)
def test_pipeline_recovers_noise_level(method):
    noise = 0.5
    scene = known_rotation_scene(1, num_cameras=6, num_points=60, outlier_fraction=0.05, noise_px=noise)
    result = structure_and_motion(
        scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, delta=3.0, method=method, backend="exact"
    )
    removal = result.removal
    assert removal.certified, removal.message
    recall = np.mean(~removal.inliers[scene.is_outlier])
    assert recall >= 0.9
    # After bundle adjustment the inlier RMS is at the noise level (sigma sqrt(2) per observation, less
    # the fitted degrees of freedom), and below the RMS at the LP solution.
    assert result.rms_after_ba < 1.2 * noise * np.sqrt(2)
    assert result.rms_after_ba <= result.rms_at_x + 1e-9
    if method == "linf-bisection":
        assert removal.n_solves > 5


def test_pipeline_without_ba_and_bad_method():
    scene = known_rotation_scene(2, num_cameras=4, num_points=20)
    result = structure_and_motion(
        scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, delta=3.0, backend="exact", bundle_adjust=False
    )
    assert result.rms_after_ba is None and result.cameras is None
    with pytest.raises(ValueError, match="method"):
        structure_and_motion(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, method="ransac")


def test_pipeline_without_float64_says_so_before_any_work():
    """The whole pipeline solves in float64: with 64-bit floats disabled it raises at once, naming itself, rather
    than remove outliers in float32 and fail at the bundle adjustment."""
    import jax

    from dualoutlier_jax import Float64Required

    scene = known_rotation_scene(11, num_cameras=4, num_points=20, outlier_fraction=0.1, noise_px=0.5)
    for method in METHODS:
        with jax.enable_x64(False), pytest.raises(Float64Required, match="structure_and_motion.*jax_enable_x64"):
            structure_and_motion(scene.cameras, scene.cam_idx, scene.point_idx, scene.uv, method=method)
