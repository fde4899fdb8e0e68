"""Explored-state accounting and the image comparison operator of Sec. 3.2."""

import numpy as np

from refdop.search import ExploredStates, ImageKeyer
from sims.nav import Nav


def test_explored_counts_total_and_new():
    e = ExploredStates()
    assert e.add(np.array([1, 2, 2, 3])) == 3
    e.start_iteration()
    assert e.add(np.array([3, 4])) == 1
    assert e.total == 4 and e.new_this_iteration == 1 and 4 in e and 5 not in e


def _all_states():
    cells = [(i, j, k) for i in range(16) for j in range(16) for k in range(16)
             if len({i, j, k}) == 3]
    return np.array([[*c, 15, 12, 3] for c in cells])


def test_image_key_agrees_with_exact_key_below_smallest_pixel_difference():
    sim = Nav()
    states = _all_states()
    rng = np.random.default_rng(0)
    sample = states[rng.choice(len(states), 400, replace=False)]
    imgs = sim.observe_batch_u8(sample).reshape(len(sample), -1).astype(int)
    # the smallest max-pixel difference between two distinct states of the sample
    dmin = min(np.abs(imgs[i] - imgs[i + 1:]).max(1).min() for i in range(len(imgs) - 1))
    assert dmin > 0
    xi = 0.99 * dmin / 255.0
    stream = np.concatenate([sample, sample[::-1], sample[rng.permutation(len(sample))]])
    image_keys = ImageKeyer(sim.observe_u8, xi).keys(stream)
    exact_keys = sim.keys(stream)
    # same partition: image keys equal exactly where exact keys are equal
    assert np.array_equal(image_keys[:, None] == image_keys[None, :],
                          exact_keys[:, None] == exact_keys[None, :])


def test_xi_above_the_differences_merges_states():
    """Images that differ by at most 10 grey levels are one state once xi > 10 / 255."""
    def observe(s):
        return np.full((1, 4, 4), int(s[0]), np.uint8)

    states = np.arange(11)[:, None]
    assert len(set(ImageKeyer(observe, 10.5 / 255).keys(states).tolist())) == 1
    assert len(set(ImageKeyer(observe, 0.5 / 255).keys(states).tolist())) == 11
    # the first representative wins: 0..5 are within 5 of image 0, 6..10 of image 6
    assert ImageKeyer(observe, 5.5 / 255).keys(states).tolist() == [0] * 6 + [1] * 5
