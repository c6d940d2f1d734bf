"""Network targets and their symmetries: parameter <-> target round trips, augmentation moving the PA."""

import numpy as np
import pandas as pd
import pytest
import torch

from galsurvey.moments import image_moments
from galsurvey.nets.augment import dihedral
from galsurvey.nets.targets import TASKS, decode, decode_bulge_disk, encode, encode_bulge_disk
from galsurvey.sim.psf import build_psf
from galsurvey.sim.stamps import render_stamp


def test_targets_round_trip():
    mag, re, n, q, pa = [19.2, 22.9], [0.04, 1.5], [0.4, 5.9], [0.25, 0.75], [3.0, 171.0]
    out = decode(encode(mag, re, n, q, pa), np.full((2, 6), -20.0))
    for key, want in zip(("mag", "re", "n", "q", "pa"), (mag, re, n, q, pa), strict=True):
        np.testing.assert_allclose(out[key], want, rtol=1e-5, atol=1e-4)
        assert np.all(out[f"{key}_err"] < 1e-2)


def test_bulge_disk_targets_round_trip():
    truth = pd.DataFrame({"mag": [19.0, 22.5], "bt": [0.05, 0.9], "bulge_re": [0.04, 1.2], "bulge_n": [2.1, 6.0],
                          "bulge_q": [0.55, 0.9], "disk_re": [0.2, 1.8], "disk_q": [0.25, 0.75],
                          "total_re": [0.19, 1.3], "disk_pa": [5.0, 170.0]})
    out = decode_bulge_disk(encode_bulge_disk(truth), np.full((2, 10), -20.0))
    for key in truth:
        np.testing.assert_allclose(out[key], truth[key], rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(out["bulge_mag"], truth.mag - 2.5 * np.log10(truth.bt), rtol=1e-5)
    np.testing.assert_allclose(out["disk_mag"], truth.mag - 2.5 * np.log10(1 - truth.bt), rtol=1e-5)
    assert TASKS["bulge_disk"].n_outputs == 23


@pytest.mark.parametrize(("transpose", "flip_x", "flip_y"), [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, 1, 1)])
def test_augmentation_moves_pa_like_the_image(config, transpose, flip_x, flip_y):
    p = {"mag": 18.0, "re": 0.6, "n": 1.0, "q": 0.35, "pa": 25.0, "dx": 0.0, "dy": 0.0}
    image = torch.as_tensor(render_stamp("sersic", p, config, None), dtype=torch.float32)[None, None]
    out, pa = dihedral(image, torch.tensor([25.0]), *(torch.tensor([bool(v)]) for v in (transpose, flip_x, flip_y)))
    m = image_moments(out[0, 0].numpy(), psf=build_psf(config.instrument).image)
    assert abs(((m.pa_deg - float(pa[0])) + 90) % 180 - 90) < 1.0
    assert (m.x, m.y) == pytest.approx((64.0, 64.0), abs=0.05)  # the centre pixel stays put


def test_stretch_is_asinh_to_float32_precision():
    """The preprocessing's own asinh is as close to the float64 value as torch.asinh over every value a stamp
    holds, keeps the sign (and -0), and preprocess() stretches with it."""
    from galsurvey.nets.targets import ASINH_SCALE, _asinh, preprocess

    x = torch.logspace(-30, 30, 20001) * torch.where(torch.arange(20001) % 2 == 0, 1.0, -1.0)
    x = torch.cat([x, torch.tensor([0.0, -0.0, 0.5, -0.5, 1.0, 3.0])])
    exact = torch.asinh(x.double())
    relative = ((_asinh(x).double() - exact).abs() / exact.abs().clamp(min=1e-300)).max()
    assert relative <= 1.5e-7 and torch.equal(torch.signbit(_asinh(x)), torch.signbit(x))
    stamp = np.array([[[0.02, -0.3], [np.nan, 40.0]]], dtype=np.float32)
    want = torch.asinh(torch.tensor([[[[0.02, -0.3], [0.0, 40.0]]]]) / ASINH_SCALE)
    assert torch.allclose(preprocess(stamp), want, rtol=3e-7, atol=0)
