"""The networks' shapes."""

import pytest
import torch

from galsurvey.nets.architectures import build_network


@pytest.mark.parametrize("name", ["galnet", "paper"])
def test_architectures_shapes(name):
    net = build_network(name)
    assert net(torch.zeros(3, 1, 128, 128)).shape == (3, 12)
