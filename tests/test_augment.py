"""Training-time image augmentation (model.augment, issue 28): off draws nothing and changes nothing; each
effect changes the image the way it says and keeps its shape and type; a training sample keeps its pose,
depth and targets exact."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("torch")

from grip.data.toy import toy_pair  # noqa: E402
from grip.errors import GripInputError  # noqa: E402
from model.augment import EFFECTS, augment_image, motion_kernel  # noqa: E402


@pytest.fixture(scope="module")
def rgb():
    return toy_pair(120, 160, seed=1)[0]


def test_off_is_the_identity_and_draws_nothing(rgb):
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    assert augment_image(rgb, rng) is rgb
    assert rng.bit_generator.state == state


CASES = [("color", 1.0), ("vignette", 0.8), ("blur", 1.0), ("noise", 16.0), ("jpeg", 1.0)]


@pytest.mark.parametrize("effect, strength", CASES)
def test_each_effect_changes_the_image_and_keeps_its_shape(rgb, effect, strength):
    assert effect in EFFECTS
    out = augment_image(rgb, np.random.default_rng(3), **{effect: strength})
    assert out.shape == rgb.shape and out.dtype == np.uint8 and out.flags.c_contiguous
    assert np.abs(out.astype(int) - rgb).mean() > 0.5, effect
    again = augment_image(rgb, np.random.default_rng(3), **{effect: strength})
    np.testing.assert_array_equal(out, again)  # seeded


def test_vignette_darkens_the_corners_not_the_centre(rgb):
    flat = np.full_like(rgb, 200)
    out = augment_image(flat, np.random.default_rng(0), vignette=0.9).astype(int)
    h, w = flat.shape[:2]
    assert out[h // 2, w // 2].min() >= 198 and out[0, 0].max() < 200


def test_blur_kernels_keep_brightness_and_smooth_an_edge():
    for length, angle in ((3, 0.0), (7.5, 0.7), (9, np.pi / 2)):
        k = motion_kernel(length, angle)
        assert k.shape[0] % 2 == 1 and k.shape[0] >= 3 and abs(k.sum() - 1) < 1e-6
    edge = np.zeros((40, 40, 3), np.uint8)
    edge[:, 20:] = 255
    out = augment_image(edge, np.random.default_rng(1), blur=1.0)
    row = out[20, 14:26, 0]
    assert ((row > 0) & (row < 255)).any()  # a ramp, not a step
    assert abs(out.astype(float).mean() - edge.astype(float).mean()) < 3


def test_color_keeps_the_image_in_range_and_moves_its_mean(rgb):
    means = [augment_image(rgb, np.random.default_rng(s), color=1.0).mean() for s in range(8)]
    assert np.std(means) > 2 and all(0 <= m <= 255 for m in means)


def test_config_bounds_are_checked(cfg):
    with pytest.raises(GripInputError, match="aug_blur"):
        dataclasses.replace(cfg.train, aug_blur=1.5)
    with pytest.raises(GripInputError, match="aug_noise"):
        dataclasses.replace(cfg.train, aug_noise=-1.0)


def test_a_training_sample_keeps_pose_depth_and_targets(cfg):
    from model.data import prepare_sample

    rgb, depth, cloud, K, T = toy_pair(128, 160, seed=9)
    on = cfg.replace(train=dataclasses.replace(cfg.train, aug_color=1.0, aug_blur=1.0, aug_noise=4.0,
                                               aug_jpeg=1.0, aug_vignette=0.5))  # fmt: skip
    plain = prepare_sample(rgb, depth, cloud, K, T, cfg, train=True, rng=np.random.default_rng(5))
    augmented = prepare_sample(rgb, depth, cloud, K, T, on, train=True, rng=np.random.default_rng(5))
    np.testing.assert_array_equal(plain.T_camera_from_cloud, augmented.T_camera_from_cloud)
    np.testing.assert_array_equal(plain.eval_points, augmented.eval_points)  # drawn before the image
    np.testing.assert_array_equal(plain.depth_f, augmented.depth_f)
    assert not np.array_equal(plain.image, augmented.image)
    np.testing.assert_array_equal(plain.targets["gt_pixel"], augmented.targets["gt_pixel"])
