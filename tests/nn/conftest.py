"""Network tests run single-threaded: their tensors are tiny, so intra-op threads only add
synchronisation cost (and stall badly when the CPU is shared). Restored after each test."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True)
def _single_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
