"""torch's thread count is process-wide: library calls change it only for their own duration."""
import pytest
import torch

from torchretarget.core.threads import shared_pool, torch_threads


def test_torch_threads_restores_after_the_block_and_after_an_error():
    before = torch.get_num_threads()
    other = 1 if before > 1 else 2
    with torch_threads(other) as n:
        assert n == other == torch.get_num_threads()
        with torch_threads(None):  # None keeps the current count
            assert torch.get_num_threads() == other
    assert torch.get_num_threads() == before
    with pytest.raises(ValueError):
        with torch_threads(other):
            raise ValueError
    assert torch.get_num_threads() == before


def test_library_calls_leave_the_thread_count_alone():
    from torchretarget.match import match_shapes

    before = torch.get_num_threads()
    t = torch.linspace(0, 6.283, 31)[:-1]
    circle = torch.stack([torch.cos(t), torch.sin(t)], -1)[None] * 40 + 64
    match_shapes(circle, circle.flip(1).roll(3, 1))  # small: runs on one thread inside
    assert torch.get_num_threads() == before
    assert shared_pool() is shared_pool()  # one pool for the package
