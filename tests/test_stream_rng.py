"""The corruption stream's generator is ``default_rng([STREAM_TAG, seed, episode, step])``,
whichever way ``stream_rng`` builds it: its fast path (words below 2**32 as a uint32 array)
must give the very same stream, or every paired stream of existing results would move."""

import numpy as np
import pytest

from mmbench.wrappers import STREAM_TAG, stream_rng


def reference(seed: int, episode: int, step: int) -> np.random.Generator:
    return np.random.default_rng([STREAM_TAG, seed, episode, step])


@pytest.mark.parametrize("seed,episode,step", [
    (0, 0, 1), (0, 49, 199), (7, 1000, 999), (2**31, 3, 5), (2**32 - 1, 2**32 - 1, 2**32 - 1),
    (2**32, 0, 1), (2**40 + 3, 5, 6), (1, 2**33, 2),  # above one word: the plain path
])
def test_the_stream_is_default_rngs(seed, episode, step):
    a, b = reference(seed, episode, step), stream_rng(seed, episode, step)
    assert np.array_equal(a.bit_generator.random_raw(16), b.bit_generator.random_raw(16))
    assert a.random() == b.random() and np.array_equal(a.choice(5, 2, replace=False),
                                                       b.choice(5, 2, replace=False))


def test_random_triples_give_the_same_streams():
    rng = np.random.default_rng(0)
    for _ in range(2000):
        seed, episode, step = (int(x) for x in rng.integers(0, 2**32, 3))
        assert np.array_equal(reference(seed, episode, step).bit_generator.random_raw(4),
                              stream_rng(seed, episode, step).bit_generator.random_raw(4))
