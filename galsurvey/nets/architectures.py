"""CNN architectures: ``galnet``, ``paper`` (Tuccillo et al. 2017) and ``conditioned_galnet``.

All map a (N, 1, 128, 128) stretched stamp to (N, n_outputs): by default 2 * N_TARGETS,
the means and the log-variances of the single-Sérsic targets; a task with more targets or
a class head (``galsurvey.nets.targets.Task``) sets ``n_outputs``. ``conditioned_galnet``
also takes each stamp's condition vector (its noise and PSF, :mod:`galsurvey.nets.conditions`);
its ``conditioned`` attribute is True.
"""

from __future__ import annotations

import torch
from torch import nn

from .conditions import N_CONDITIONS
from .targets import N_TARGETS

__all__ = ["ARCHITECTURES", "ConditionedGalNet", "GalNet", "PaperNet", "build_network", "is_conditioned"]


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


class ConditionedGalNet(nn.Module):
    """``galnet`` told the conditions: the same trunk, whose stages are modulated by the stamp's noise and
    PSF (feature-wise affine maps, FiLM: Perez et al. 2018), and a head that also sees them.

    The condition vector goes through a small MLP (``N_CONDITIONS`` -> 64 -> 64); after each stage a linear
    map of that embedding gives a per-channel scale ``1 + gamma`` and shift ``beta``; the flattened 4×4
    features and the embedding feed the fully connected layers. The extra cost is a few thousand
    multiply-adds per stamp: the forward pass costs what ``galnet``'s does.
    """

    conditioned = True

    def __init__(self, width: int = 32, stem_stride: int = 4, n_outputs: int = 2 * N_TARGETS,
                 n_conditions: int = N_CONDITIONS, embedding: int = 64):
        super().__init__()
        w = width
        chans = [w, 2 * w, 4 * w, 8 * w][(stem_stride // 2 - 1):]
        self.stem = _conv_bn(1, w, stride=stem_stride, kernel=2 * stem_stride + 1)
        stages, films, c = [], [], w
        for c_out in chans:
            stages.append(nn.Sequential(_conv_bn(c, c_out, stride=2), _Residual(c_out)))
            films.append(nn.Linear(embedding, 2 * c_out))
            c = c_out
        self.stages = nn.ModuleList(stages)
        self.films = nn.ModuleList(films)
        for film in self.films:  # start as the identity modulation
            nn.init.zeros_(film.weight)
            nn.init.zeros_(film.bias)
        self.embed = nn.Sequential(nn.Linear(n_conditions, embedding), nn.ReLU(inplace=True),
                                   nn.Linear(embedding, embedding), nn.ReLU(inplace=True))
        self.head = nn.Sequential(nn.Linear(c * 16 + embedding, 256), nn.ReLU(inplace=True),
                                  nn.Linear(256, n_outputs))

    def forward(self, x, conditions):
        """Network outputs of a batch of stretched stamps and their condition vectors.

        Parameters
        ----------
        x : (N, 1, 128, 128) float32 tensor
            Stamps through :func:`~galsurvey.nets.targets.preprocess`.
        conditions : (N, N_CONDITIONS) float32 tensor
            :func:`~galsurvey.nets.conditions.condition_vectors` of the stamps.

        Returns
        -------
        (N, n_outputs) tensor
        """
        e = self.embed(conditions.to(x.dtype) if conditions.dtype != x.dtype else conditions)
        h = self.stem(x)
        for stage, film in zip(self.stages, self.films, strict=True):
            h = stage(h)
            gamma, beta = film(e).to(h.dtype).chunk(2, dim=1)
            scale, shift = (1 + gamma)[:, :, None, None], beta[:, :, None, None]
            # In place where no gradient is kept (prediction): the same numbers, two fewer feature maps.
            h = h.mul_(scale).add_(shift) if not torch.is_grad_enabled() else h * scale + shift
        return self.head(torch.cat([h.flatten(1), e.to(h.dtype)], dim=1))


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


ARCHITECTURES = {"galnet": GalNet, "paper": PaperNet, "conditioned_galnet": ConditionedGalNet}


def build_network(name: str, **kwargs) -> nn.Module:
    """The network ``name`` (``galnet`` or ``paper``), initialized (lazy layers materialized).

    Parameters
    ----------
    name : {"galnet", "paper", "conditioned_galnet"}
        Key of :data:`ARCHITECTURES`; the model card's ``architecture``.
    **kwargs
        Passed to the class: ``width, stem_stride, n_outputs`` (galnet, conditioned_galnet),
        ``dropout, n_outputs`` (paper).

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
        x = torch.zeros(2, 1, 128, 128)
        net(x, torch.zeros(2, N_CONDITIONS)) if is_conditioned(net) else net(x)
    return net


def is_conditioned(net: nn.Module) -> bool:
    """True for a network that takes condition vectors beside the stamps.

    Parameters
    ----------
    net : torch.nn.Module
    """
    return bool(getattr(net, "conditioned", False))
