"""Can a flux measured from the data alone tell galaxies fainter than the trained ones from the faintest trained?
(issue 12, the domain flag's faint end; docs/results.md, "Galaxies outside the trained magnitudes and sizes").

    python benchmarks/faint_end_flux.py STORE TABLE [--model MODEL_DIR]

The CNN answers 26.4-26.8 mag for galaxies of 27.2-28 mag at the Wide rms and the refined fit finds no signal, so
the domain flag cannot see them (0 of 71 flagged). This tries the flux of each galaxy's stamp along the CNN's own
single-Sérsic answer drawn with the PSF (the linear amplitude of that template, which the data set alone and can
put anywhere, negative included), its error from the stamp's own noise covariance (measured on the residual as
the refined fit measures it), and flags a galaxy where the flux plus its 1σ lies below the
model card's ``faintest_flux_to_rms`` times the stamp's rms. It reports, per true-magnitude bin, the share
flagged, of the galaxies truly outside the card's faint limit and of those inside (false flags). ``STORE`` is a
stamp store with ``truth.parquet`` (e.g. ``benchmarks/galaxy_domain.py make``'s ``faint``), ``TABLE`` its
``galsurvey measure`` table. Not shipped: an experiment, and not a test.
"""

from __future__ import annotations

import argparse

import numpy as np
import pandas as pd
import torch

from galsurvey.conventions import mag_to_flux
from galsurvey.io.stamp_inputs import read_stamp_input
from galsurvey.moments import weighted_centroids
from galsurvey.nets.cards import ModelCards
from galsurvey.nets.domain import TrainingDomain
from galsurvey.nets.render import render_sersic
from galsurvey.refine.lm import _noise_autocovariance


def template_flux(images, good, templates, rms):
    """The templates' linear amplitudes in the images (unit-flux templates: a flux, e-/s) and their 1σ errors
    from each image's residual autocovariance, tapered at lags up to the refined fit's ``NOISE_LAGS``
    (:func:`galsurvey.refine.lm._noise_autocovariance`, the estimator of its errors)."""
    images, templates = np.where(good, images, 0.0), np.where(good, templates, 0.0)
    power = (templates * templates).sum(axis=(1, 2))
    flux = (templates * images).sum(axis=(1, 2)) / power
    length = 2 * images.shape[-1]
    residual = np.where(good, images - flux[:, None, None] * templates, 0.0)
    covariance = _noise_autocovariance(torch.from_numpy(residual), torch.from_numpy(good.astype(np.float64)),
                                       length).numpy()
    spectrum = np.fft.rfft2(templates, s=(length, length))
    variance = (covariance * np.fft.irfft2(np.abs(spectrum) ** 2, s=(length, length))).sum(axis=(1, 2)) / power**2
    white = np.asarray(rms, float) ** 2 / power
    return flux, np.sqrt(variance), np.sqrt(variance / white)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("store")
    parser.add_argument("table")
    parser.add_argument("--model", default=None, help="model directory whose card's faint limit is used")
    args = parser.parse_args()
    stamps = read_stamp_input(args.store)
    measured = pd.read_parquet(args.table)
    truth = pd.read_parquet(f"{args.store}/truth.parquet").set_index("stamp_index").loc[measured.stamp_index]
    galaxies = np.isfinite(measured.cnn_mag.to_numpy())
    rows = np.flatnonzero(galaxies)
    images = np.asarray(stamps.images[:len(measured)], np.float32)[rows]
    good = np.isfinite(images) if stamps.masks is None else (
        np.isfinite(images) & ~np.asarray(stamps.masks[:len(measured)], bool)[rows])
    x, y = weighted_centroids(np.where(good, images, 0.0).astype(np.float32))
    psf = next(iter(stamps.psf_groups(slice(0, len(measured)))))[0]
    cnn = measured.iloc[rows]
    templates = render_sersic(x=x, y=y, flux=np.ones(len(rows)), re_px=cnn.cnn_re / stamps.pixel_scale_arcsec,
                              n=cnn.cnn_n, q=cnn.cnn_q, pa_deg=cnn.cnn_pa, psf=psf, size=images.shape[-1]).numpy()
    rms = np.asarray(stamps.background_rms, float)[rows]
    flux, flux_err, correlation = template_flux(images, good, templates, rms)
    limit = TrainingDomain.from_card(ModelCards.load(args.model).sersic).faintest_flux_to_rms
    true_mag = truth["mag"].to_numpy()[rows]
    outside = mag_to_flux(true_mag, stamps.zero_point) / rms < limit
    flagged = (flux + flux_err) / rms < limit
    print(f"{len(rows)} galaxies; faint limit {limit:.2f} x rms; the template flux's error is "
          f"{np.median(correlation):.2f} x its white-noise error (median)")
    print(f"truly outside: {outside.sum()}, flagged {flagged[outside].mean():.3f}; inside: {(~outside).sum()}, "
          f"flagged {flagged[~outside].mean():.3f}")
    print("| true mag | galaxies | flagged | median flux / error |\n|---|---|---|---|")
    for lo, hi in ((24.5, 25.5), (25.5, 26.5), (26.5, 27.0), (27.0, 27.2), (27.2, 27.5), (27.5, 28.0)):
        k = (true_mag >= lo) & (true_mag < hi)
        if k.any():
            print(f"| {lo}-{hi} | {k.sum()} | {flagged[k].mean():.3f} | {np.median(flux[k] / flux_err[k]):.1f} |")


if __name__ == "__main__":
    main()
