"""CNN architectures: ``galnet`` (the default) and ``paper`` (Tuccillo et al. 2017).

Both map a (N, 1, 128, 128) stretched stamp to (N, n_outputs): by default 2 * N_TARGETS,
the means and the log-variances of the single-Sérsic targets; a task with more targets or
a class head (``galsurvey.nets.targets.Task``) sets ``n_outputs``.
"""

from __future__ import annotations

import torch
from torch import nn

from .targets import N_TARGETS

__all__ = ["ARCHITECTURES", "GalNet", "PaperNet", "build_network"]


def _conv_bn(c_in, c_out, stride=1, kernel=3):
    return nn.Sequential(nn.Conv2d(c_in, c_out, kernel, stride=stride, padding=kernel // 2, bias=False),
                         nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class _Residual(nn.Module):
    def __init__(self, channels):
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(channels, channels, 3, padding=1, bias=False), nn.BatchNorm2d(channels), nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, 3, padding=1, bias=False), nn.BatchNorm2d(channels))

    def forward(self, x):
        return torch.relu(x + self.body(x))


class GalNet(nn.Module):
    """Default: a small residual network sized for CPU throughput.

    A 5×5 stride-2 stem (64²), then four stages that each halve the grid with a stride-2
    convolution and refine it with one residual block (32², 16², 8², 4²), a 4×4 feature
    map flattened into two fully connected layers. ``width`` scales all channel counts.
    """

    def __init__(self, width: int = 32, stem_stride: int = 2, n_outputs: int = 2 * N_TARGETS):
        super().__init__()
        w = width
        chans = [w, 2 * w, 4 * w, 8 * w][(stem_stride // 2 - 1):]
        stem = _conv_bn(1, w, stride=stem_stride, kernel=2 * stem_stride + 1)
        layers = [stem]
        c = w
        for c_out in chans:
            layers += [_conv_bn(c, c_out, stride=2), _Residual(c_out)]
            c = c_out
        self.features = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(c * 16, 256), nn.ReLU(inplace=True),
                                  nn.Linear(256, n_outputs))

    def forward(self, x):
        """Network outputs of a batch of stretched stamps.

        Parameters
        ----------
        x : (N, 1, 128, 128) float32 tensor
            Stamps through :func:`~galsurvey.nets.targets.preprocess` (asinh-stretched e-/s).

        Returns
        -------
        (N, n_outputs) tensor
            Means, log-variances and class logits, laid out as in :mod:`galsurvey.nets.targets`.
        """
        return self.head(self.features(x))


class PaperNet(nn.Module):
    """Tuccillo et al. 2017: six convolutions (3×3 and 2×2, ReLU), three 2×2 max-pools,
    two of them followed by dropout, and two fully connected layers (trained with SGD).

    The paper fitted one parameter at a time; here the last layer gives all targets jointly.
    """

    def __init__(self, dropout: float = 0.25, n_outputs: int = 2 * N_TARGETS):
        super().__init__()
        self.features = nn.Sequential(
            nn.Conv2d(1, 32, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(32, 32, 2), nn.ReLU(inplace=True),
            nn.MaxPool2d(2), nn.Dropout(dropout),
            nn.Conv2d(32, 64, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(64, 64, 2), nn.ReLU(inplace=True),
            nn.MaxPool2d(2), nn.Dropout(dropout),
            nn.Conv2d(64, 128, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(128, 128, 2), nn.ReLU(inplace=True),
            nn.MaxPool2d(2),
        )
        self.head = nn.Sequential(nn.Flatten(), nn.LazyLinear(256), nn.ReLU(inplace=True),
                                  nn.Linear(256, n_outputs))

    def forward(self, x):
        """Network outputs of a batch of stretched stamps.

        Parameters
        ----------
        x : (N, 1, 128, 128) float32 tensor
            Stamps through :func:`~galsurvey.nets.targets.preprocess` (asinh-stretched e-/s).

        Returns
        -------
        (N, n_outputs) tensor
            Means, log-variances and class logits, laid out as in :mod:`galsurvey.nets.targets`.
        """
        return self.head(self.features(x))


ARCHITECTURES = {"galnet": GalNet, "paper": PaperNet}


def build_network(name: str, **kwargs) -> nn.Module:
    """The network ``name`` (``galnet`` or ``paper``), initialized (lazy layers materialized).

    Parameters
    ----------
    name : {"galnet", "paper"}
        Key of :data:`ARCHITECTURES`; the model card's ``architecture``.
    **kwargs
        Passed to the class: ``width, stem_stride, n_outputs`` (galnet), ``dropout, n_outputs`` (paper).

    Returns
    -------
    torch.nn.Module
        The network in eval mode, for (N, 1, 128, 128) input.

    Raises
    ------
    InputError
        If ``name`` is not a known architecture.
    """
    if name not in ARCHITECTURES:
        from ..errors import InputError

        raise InputError(f"unknown architecture {name!r}; choose one of {', '.join(ARCHITECTURES)}")
    net = ARCHITECTURES[name](**kwargs)
    with torch.no_grad():
        net.eval()
        net(torch.zeros(2, 1, 128, 128))
    return net
