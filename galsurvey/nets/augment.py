"""Symmetries of a stamp that training may use: transposes and flips, with the PA moved to match.

Each keeps the nominal centre pixel (64, 64) in place (a flip is followed by a one-pixel
roll; the wrapped edge column is noise). With ``pa`` counter-clockwise from +y:
a transpose (x <-> y) sends pa to 90 - pa, a flip of x or of y sends pa to -pa.
"""

from __future__ import annotations

import torch

__all__ = ["dihedral"]


def _flip(x: torch.Tensor, dim: int) -> torch.Tensor:
    return torch.roll(torch.flip(x, dims=(dim,)), shifts=1, dims=dim)


def dihedral(images: torch.Tensor, pa_deg: torch.Tensor, transpose: torch.Tensor, flip_x: torch.Tensor,
             flip_y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Apply per-stamp transpose / flip_x / flip_y (bool tensors of shape (N,)) to (N, 1, H, W).

    Returns the transformed images and position angles (degrees, [0, 180)).

    Parameters
    ----------
    images : (N, 1, H, W) float tensor
        Stamps (any units; training passes the stretched network input); H = W for a transpose.
    pa_deg : (N,) float tensor
        Position angles, degrees counter-clockwise from +y.
    transpose : (N,) bool tensor
        Swap x and y of these stamps (first).
    flip_x : (N,) bool tensor
        Reverse the columns of these stamps (after the transpose).
    flip_y : (N,) bool tensor
        Reverse the rows of these stamps (last).

    Returns
    -------
    images : (N, 1, H, W) tensor
        A transformed copy; the inputs are not changed.
    pa_deg : (N,) tensor
        The matching position angles, degrees in [0, 180).
    """
    out = images.clone()
    pa = pa_deg.clone()
    t = transpose.nonzero().flatten()
    out[t] = out[t].transpose(-1, -2)
    pa[t] = 90.0 - pa[t]
    fx = flip_x.nonzero().flatten()
    out[fx] = _flip(out[fx], -1)
    pa[fx] = -pa[fx]
    fy = flip_y.nonzero().flatten()
    out[fy] = _flip(out[fy], -2)
    pa[fy] = -pa[fy]
    return out, torch.remainder(pa, 180.0)
