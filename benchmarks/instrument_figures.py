"""The instrument and noise figures quoted in docs/simulation.md.

    python benchmarks/instrument_figures.py

Prints the PSF FWHM (with and without the broadening), the light the PSF image leaves out,
the background rms at each CANDELS depth and the pixel correlations of the noise.
"""

from __future__ import annotations

import dataclasses

import galsim
import numpy as np

from galsurvey.config import DEPTH_PRESETS, Instrument, NoiseModel
from galsurvey.sim.noise import background_rms, correlation_function, noise_field
from galsurvey.sim.psf import build_psf


def main():
    inst = Instrument()
    psf = build_psf(inst)
    print(f"effective PSF FWHM (optics + {inst.broadening_fwhm_arcsec}″ Gaussian + pixel): {psf.fwhm_arcsec:.4f}″")
    optics = galsim.OpticalPSF(lam=inst.wavelength_nm, diam=inst.diameter_m, obscuration=inst.obscuration,
                               nstruts=inst.n_struts, strut_thick=inst.strut_thickness,
                               strut_angle=inst.strut_angle_deg * galsim.degrees, scale_unit=galsim.arcsec)
    fine = optics.drawImage(nx=401, ny=401, scale=0.003, method="no_pixel")
    print(f"optics alone FWHM: {fine.calculateFWHM():.4f}″")
    full = galsim.Convolve(optics, galsim.Gaussian(fwhm=inst.broadening_fwhm_arcsec), galsim.Pixel(0.06))
    big = full.drawImage(nx=401, ny=401, scale=0.06, method="no_pixel").array
    half = inst.psf_size_px * inst.pixel_scale_arcsec / 2
    yy, xx = (np.mgrid[:401, :401] - 200) * 0.06
    inside = np.hypot(xx, yy) <= half
    print(f"light of the untruncated PSF beyond r = {half:.2f}″ (left out): {1 - big[inside].sum() / big.sum():.4f}")
    print(f"peak pixel of the effective PSF: {psf.image.max():.4f}")
    for name, preset in DEPTH_PRESETS.items():
        model = dataclasses.replace(NoiseModel(), **preset)
        print(f"{name}: 5σ H = {preset['depth_5sigma_ab']}, "
              f"background rms = {background_rms(model, inst):.5f} e-/s/pixel,"
              f" exposure {preset['exposure_time_s']:.0f} s")
    rho = correlation_function(NoiseModel())
    r = NoiseModel().correlation_radius_px
    print("pixel correlation rho(dy, dx), centre = (0, 0):")
    for dy in range(-2, 3):
        print("   " + " ".join(f"{rho[r + dy, r + dx]:6.3f}" for dx in range(-2, 3)))
    field = noise_field(NoiseModel(), inst)
    image = field.draw((2048, 2048), np.random.default_rng(0))
    lag = np.mean(image[:, 1:] * image[:, :-1]) / image.var()
    print(f"realization 2048²: rms = {image.std():.5f} e-/s, lag-(0,1) correlation = {lag:.3f}")


if __name__ == "__main__":
    main()
