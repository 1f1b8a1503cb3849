"""Frame preprocessing (grey, block mean) and the pixel envs' frames."""

import gymnasium as gym
import numpy as np
import pytest

from resilbench.envs.pixels import FramePreprocessor, RenderObservation, block_mean, rgb_to_grey


def test_grey_uses_itu_r_601_luma_rounded_like_opencv():
    rgb = np.array([[[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 255], [0, 0, 0], [10, 200, 30]]], np.uint8)
    # 0.299 * 255 = 76.2, 0.587 * 255 = 149.7, 0.114 * 255 = 29.1, and 0.299*10 + 0.587*200 + 0.114*30 = 123.8
    np.testing.assert_array_equal(rgb_to_grey(rgb), [[76, 150, 29, 255, 0, 124]])


def test_grey_matches_the_float_formula_within_rounding():
    rgb = np.random.default_rng(0).integers(0, 256, (40, 60, 3), dtype=np.uint8)
    exact = rgb.astype(np.float64) @ np.array([0.299, 0.587, 0.114])
    # 15-bit weights are within 1e-5 of the exact ones: at most 0.5 from rounding plus 0.003.
    assert np.abs(rgb_to_grey(rgb) - exact).max() <= 0.503


def test_block_mean_averages_blocks_and_rounds_half_to_even():
    image = np.zeros((4, 8), np.uint8)
    image[:, 4:] = 3
    image[0, 4] = 11  # block sum 3 * 15 + 11 = 56: mean 3.5, rounds to 4 (even)
    np.testing.assert_array_equal(block_mean(image, 4), [[0, 4]])
    image[0, 4] = 27  # 72 / 16 = 4.5: rounds to 4 (even), not 5
    np.testing.assert_array_equal(block_mean(image, 4), [[0, 4]])
    image[0, 4] = 28  # 73 / 16 = 4.5625: rounds up to 5
    np.testing.assert_array_equal(block_mean(image, 4), [[0, 5]])
    with pytest.raises(ValueError):
        block_mean(np.zeros((5, 8), np.uint8), 4)


def test_block_mean_equals_a_reshaped_mean():
    image = np.random.default_rng(1).integers(0, 256, (400, 600), dtype=np.uint8)
    reference = image.reshape(100, 4, 150, 4).mean(axis=(1, 3))
    np.testing.assert_array_equal(block_mean(image, 4), np.round(reference).astype(np.uint8))


def test_preprocessor_shapes_and_fresh_arrays():
    rgb = np.random.default_rng(2).integers(0, 256, (8, 12, 3), dtype=np.uint8)
    grey = FramePreprocessor((8, 12), grey=True, shrink=4)
    assert grey(rgb).shape == grey.shape == (2, 3)
    colour = FramePreprocessor((8, 12), grey=False, shrink=2)
    out = colour(rgb)
    assert out.shape == colour.shape == (4, 6, 3)
    np.testing.assert_array_equal(out[..., 1], block_mean(np.ascontiguousarray(rgb[..., 1]), 2))
    same = FramePreprocessor((8, 12), grey=False)
    assert same(rgb) is not rgb and np.array_equal(same(rgb), rgb)
    first = grey(rgb)
    grey(255 - rgb)  # reusing work arrays must not change frames already returned
    np.testing.assert_array_equal(first, grey(rgb))
    with pytest.raises(ValueError):
        grey(rgb[:4])


def test_render_observation_needs_rgb_array_rendering():
    with pytest.raises(ValueError, match="rgb_array"):
        RenderObservation(gym.make("CartPole-v1"), (400, 600))


def test_pixel_cartpole_frame_is_the_shrunk_grey_render():
    from resilbench.envs import pixel_cartpole

    env = pixel_cartpole.make()
    obs, _ = env.reset(seed=0)
    assert obs.shape == (100, 150) and obs.dtype == np.uint8
    np.testing.assert_array_equal(obs, block_mean(rgb_to_grey(env.render()), 4))
    # White background, a dark cart and pole: the frame is mostly light with some dark pixels.
    assert np.median(obs) == 255 and obs.min() < 100
    # The cart moves when pushed, so frames change.
    for _ in range(5):
        later, *_ = env.step(1)
    assert not np.array_equal(obs, later)
    assert env.spec.max_episode_steps == 200
    env.close()
