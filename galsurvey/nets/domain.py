"""Where a model's training ends: the conditions it was trained on, and whether a stamp lies inside them.

A CNN is right only for the noise and the PSF it was trained on (docs/results.md: at 1.45×
the training noise its magnitudes are biased by +0.04 to +0.08 mag and ±1σ holds 22% of the
truths; with a PSF 5.6% narrower its Sérsic indices are biased by +7%). The model card
records its :class:`TrainingDomain`; :func:`galsurvey.infer.infer` flags every stamp outside
it (``cnn_flags`` bit :attr:`~galsurvey.io.catalog.CnnFlag.DOMAIN`), and an input wholly
outside it (:meth:`TrainingDomain.refusal`) is refused unless the user forces it.

The card's ranges say nothing of the PSF's shape: a PSF of a trained FWHM but unlike every trained
profile (an Airy core, a broad halo) passes them, and the CNN's Sérsic indices are then biased by +17%
to +32%, ±1σ holding 11-36% of their truths (docs/results.md, "On stamps galsurvey did not make").
The refined fits, which use the PSF image itself, are right there, so they are the check (without
refinement, a sample of each PSF's galaxies is refined for it, ``galsurvey.infer.JUDGING_SAMPLE``):
a PSF (one, or each field's) whose refined galaxies lie beyond :data:`DISAGREEMENT_SIGMA` of the CNN's
answer for more than :data:`DISAGREEMENT_LIMIT` of them (:func:`disagreement`) is outside what the CNN
knows, and :func:`galsurvey.infer.infer` flags all its stamps ``CnnFlag.DOMAIN`` too.

Nor do they say how the noise is correlated. The CNN is told each stamp's per-pixel rms, and its errors assume
pixels correlated as in its training noise; noise correlated more (drizzled with another kernel, resampled)
has more of its power at the scales of galaxies. :func:`noise_correlation` compares the input's smoothed-noise
ratio (:mod:`galsurvey.detect.noise`: how much of the rms a 3-px smoothing leaves) with the training
noise's (:func:`training_noise_ratio`) and says when they differ by more than
:data:`NOISE_CORRELATION_TOLERANCE`: ``run`` and ``measure`` warn and record it.

Nor do they say which galaxies the network saw. A galaxy brighter, fainter for its noise, larger or smaller
than any it was trained on gets an extrapolation: the shipped survey network, trained on galaxies from 17 mag
to each field's depth and of re 0.03-1.9″, measured galaxies of re 2.2-5″ or of 14.5-17 mag among ordinary
ones without a word, and where they were most of an input the refined fits disagreed with it so often that the
PSF was blamed (docs/results.md, "Galaxies outside the trained magnitudes and sizes"). The card's domain
records the training galaxies' ranges (:func:`galaxy_ranges`: brightest magnitude, faintest flux for the
noise, radii), and a galaxy measured outside them by more than its error
(:meth:`TrainingDomain.galaxies_inside`, on its class's answer: the refined fit's magnitude and radius where it
converged, else the CNN's) is flagged ``CnnFlag.DOMAIN`` and left out of the PSF's judgement. Galaxies fainter
than the faintest trained are not caught: the CNN's answer for them stays at the faintest it learned.

A card written by ``galsurvey train`` holds the domain of its training set (``domain``).
Cards made before that hold the single noise level and PSF they were trained on; their
domain is that condition within the tolerances below, with the PSF's FWHM measured by
:func:`~galsurvey.psf_image.psf_fwhm_arcsec` on the instrument's PSF model (rebuilt with
GalSim, once). ``python -m galsurvey.nets.domain MODEL_DIR`` writes it into such a card;
the shipped cards hold it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..conventions import mag_to_flux
from ..errors import InputError
from ..psf_image import psf_fwhm_arcsec

__all__ = ["DISAGREEMENT_LIMIT", "DISAGREEMENT_MIN_GALAXIES", "DISAGREEMENT_SIGMA", "MAG_TOLERANCE",
           "NOISE_CORRELATION_TOLERANCE", "NOISE_TOLERANCE", "PSF_TOLERANCE", "REFUSE_NOISE_FACTOR",
           "REFUSE_PSF_FACTOR", "SIZE_TOLERANCE", "TrainingDomain", "disagreement", "galaxy_ranges",
           "noise_correlation", "training_noise_ratio", "write_card_domain"]

#: A model trained at one noise level is trusted within this relative distance of it.
NOISE_TOLERANCE = 0.10
#: A model trained with one PSF is trusted for PSFs whose FWHM lies within this relative distance of its own.
PSF_TOLERANCE = 0.02
#: A galaxy is trusted this far (mag) beyond the magnitudes of the training galaxies, bright and faint.
MAG_TOLERANCE = 0.2
#: A galaxy is trusted this far (relative) beyond the half-light radii of the training galaxies.
SIZE_TOLERANCE = 0.10
#: An input whose PSF FWHM is this many times wider (or narrower) than the trained range is refused.
REFUSE_PSF_FACTOR = 2.0
#: An input whose typical noise is this many times above (or below) the trained range is refused.
REFUSE_NOISE_FACTOR = 3.0
#: An input whose smoothed-noise ratio lies this far (relative) from the training noise's is correlated
#: differently from it. Measured ratios scatter by ~1% on galsurvey's own noise (0.405-0.414 against 0.410); the
#: [1/4, 1/2, 1/4]-smoothed noise of the independent test fields lies 23% above it, white noise 47% below.
NOISE_CORRELATION_TOLERANCE = 0.10
#: A galaxy's refined fit disagrees with the CNN where it lies beyond this many of the CNN's errors in any of
#: mag, re, n and q.
DISAGREEMENT_SIGMA = 3.0
#: A PSF whose refined galaxies disagree with the CNN more often than this is outside what the CNN knows. Inside
#: the domain 0.1% of them disagree on galsurvey's own CANDELS-Wide stamps, 0.9% on the pipeline's cutouts of the
#: 16384² benchmark mosaic (at most 4.1% in a tile) and 2.6-6.8% on stamps of a Moffat PSF made by other code;
#: with an Airy or a core + halo PSF of trained FWHMs, 44-81%
#: (docs/results.md, "On stamps galsurvey did not make").
DISAGREEMENT_LIMIT = 0.2
#: Fewer refined galaxies than this under one PSF are not judged.
DISAGREEMENT_MIN_GALAXIES = 30


@dataclass(frozen=True)
class TrainingDomain:
    """The conditions a model was trained on, as ranges.

    Attributes
    ----------
    background_rms : (float, float)
        Background rms per pixel of the training stamps, e-/s.
    psf_fwhm_arcsec : (float, float)
        FWHM of the training PSFs, arcsec (measured by :func:`~galsurvey.psf_image.psf_fwhm_arcsec`).
    pixel_scale_arcsec : float
    brightest_mag_ab : float or None
        The training galaxies' brightest total magnitude, less :data:`MAG_TOLERANCE` (None: not recorded, cards
        before 2026-12-24 and models trained on stamp sets: no limit).
    faintest_flux_to_rms : float or None
        Their faintest total flux over the background rms per pixel of its stamp (e-/s over e-/s per pixel),
        less :data:`MAG_TOLERANCE`: the faint limit at every depth (at the CANDELS-Wide rms of 0.00464 e-/s, a
        ratio of 67 is 27.2 mag at the F160W zero point).
    re_arcsec : (float, float) or None
        Their semi-major half-light radii (a bulge + disk's total), widened by :data:`SIZE_TOLERANCE`.
    """

    background_rms: tuple[float, float]
    psf_fwhm_arcsec: tuple[float, float]
    pixel_scale_arcsec: float
    brightest_mag_ab: float | None = None
    faintest_flux_to_rms: float | None = None
    re_arcsec: tuple[float, float] | None = None

    @classmethod
    def from_training_set(cls, *, background_rms, psf_fwhm_arcsec, pixel_scale_arcsec: float,
                          galaxies: dict | None = None) -> TrainingDomain:
        """The domain of a training set: the range of its stamps' noise and PSF FWHMs, widened by the tolerances
        (a set made at one condition is trusted as near it as a single-condition model), and its galaxies'.

        Parameters
        ----------
        background_rms : array of float
            Background rms per pixel of the training stamps (or of their stores), e-/s.
        psf_fwhm_arcsec : array of float
            FWHM of their PSFs, arcsec.
        pixel_scale_arcsec : float
        galaxies : dict, optional
            Their galaxies' ranges, :func:`galaxy_ranges` (None: not recorded).
        """
        rms, fwhm = np.asarray(background_rms, float), np.asarray(psf_fwhm_arcsec, float)
        return cls((float(rms.min() * (1 - NOISE_TOLERANCE)), float(rms.max() * (1 + NOISE_TOLERANCE))),
                   (float(fwhm.min() * (1 - PSF_TOLERANCE)), float(fwhm.max() * (1 + PSF_TOLERANCE))),
                   float(pixel_scale_arcsec), **(galaxies or {}))

    @classmethod
    def from_card(cls, card: dict) -> TrainingDomain:
        """The domain a model card records, or, for a card without one, its single training condition.

        Parameters
        ----------
        card : dict
            A model card (``model_card.json``).
        """
        if "domain" in card:
            d = card["domain"]
            def number(key):
                return None if d.get(key) is None else float(d[key])

            return cls(tuple(d["background_rms"]), tuple(d["psf_fwhm_arcsec"]), float(d["pixel_scale_arcsec"]),
                       number("brightest_mag_ab"), number("faintest_flux_to_rms"),
                       tuple(map(float, d["re_arcsec"])) if d.get("re_arcsec") else None)
        from ..config import Instrument  # only for cards made before the domain was recorded
        from ..sim.psf import build_psf, measure_fwhm_arcsec  # the PSF model, rebuilt once to measure it

        inst = card["instrument"]
        psf = build_psf(Instrument(pixel_scale_arcsec=inst["pixel_scale_arcsec"])).image
        # The card keeps only the training PSF's FWHM (GalSim's measure): rebuild it only if it is the default model.
        if inst.get("psf_source", "model") != "model" or not np.isclose(
                measure_fwhm_arcsec(psf, inst["pixel_scale_arcsec"]), inst["psf_fwhm_arcsec"], rtol=1e-3):
            raise InputError(f"the model card of {card['name']} records neither its training domain nor a PSF "
                             f"galsurvey can rebuild; retrain it with galsurvey train")
        return cls.from_training_set(background_rms=[card["noise"]["background_rms"]],
                                     psf_fwhm_arcsec=[psf_fwhm_arcsec(psf, inst["pixel_scale_arcsec"])],
                                     pixel_scale_arcsec=inst["pixel_scale_arcsec"])

    def intersection(self, other: TrainingDomain) -> TrainingDomain:
        """The conditions both domains hold (for models used together).

        Parameters
        ----------
        other : TrainingDomain
            A domain at the same pixel scale.
        """
        def overlap(a, b):
            if a is None or b is None:  # a range one domain does not record: the other's
                return a or b
            return max(a[0], b[0]), min(a[1], b[1])

        def tighter(a, b):  # of two lower limits
            return max((v for v in (a, b) if v is not None), default=None)

        return TrainingDomain(overlap(self.background_rms, other.background_rms),
                              overlap(self.psf_fwhm_arcsec, other.psf_fwhm_arcsec), self.pixel_scale_arcsec,
                              tighter(self.brightest_mag_ab, other.brightest_mag_ab),
                              tighter(self.faintest_flux_to_rms, other.faintest_flux_to_rms),
                              overlap(self.re_arcsec, other.re_arcsec))

    def to_dict(self) -> dict:
        """The card's ``domain`` entry (without the galaxy ranges it does not record)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items() if v is not None}

    def galaxies_inside(self, mag, re_arcsec, background_rms, zero_point: float, mag_err=0.0,
                        re_err=0.0) -> np.ndarray:
        """Which galaxies lie inside the magnitudes and sizes of the training galaxies.

        A galaxy is outside where it is brighter than :attr:`brightest_mag_ab`, fainter than
        :attr:`faintest_flux_to_rms` times its background rms, or of a radius beyond :attr:`re_arcsec`, by more
        than its 1σ error (a faint large galaxy measured at 2.13 ± 0.30″ is not known to lie beyond 2.0″); a
        value not known (NaN) or a range the card does not record does not put it outside.

        Parameters
        ----------
        mag : (N,) float array
            Measured total AB magnitudes.
        re_arcsec : (N,) float array
            Measured semi-major half-light radii, arcsec.
        background_rms : (N,) float array
            Background rms per pixel of each galaxy's stamp, e-/s.
        zero_point : float
            AB magnitude of 1 e-/s.
        mag_err, re_err : (N,) float arrays or float
            Their 1σ errors (NaN: none, judged as 0).

        Returns
        -------
        (N,) bool array
        """
        mag, re = np.asarray(mag, float), np.asarray(re_arcsec, float)
        mag_err, re_err = (np.nan_to_num(np.asarray(e, float), nan=0.0) for e in (mag_err, re_err))
        outside = np.zeros(mag.shape, bool)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            if self.brightest_mag_ab is not None:
                outside |= mag + mag_err < self.brightest_mag_ab
            if self.faintest_flux_to_rms is not None:
                flux_to_rms = mag_to_flux(mag - mag_err, zero_point) / np.asarray(background_rms, float)
                outside |= flux_to_rms < self.faintest_flux_to_rms
            if self.re_arcsec is not None:
                outside |= (re + re_err < self.re_arcsec[0]) | (re - re_err > self.re_arcsec[1])
        return ~outside

    def inside(self, background_rms, psf_fwhm_arcsec) -> np.ndarray:
        """Which stamps lie inside the domain.

        Parameters
        ----------
        background_rms : (N,) float array
            Each stamp's background rms per pixel, e-/s (NaN: unknown, counted outside).
        psf_fwhm_arcsec : float or (N,) float array
            FWHM of the stamps' PSF, or of each stamp's, arcsec.

        Returns
        -------
        (N,) bool array
        """
        rms = np.asarray(background_rms, float)
        lo, hi = self.background_rms
        fwhm = np.asarray(psf_fwhm_arcsec, float)
        psf_ok = (fwhm >= self.psf_fwhm_arcsec[0]) & (fwhm <= self.psf_fwhm_arcsec[1])
        with np.errstate(invalid="ignore"):
            return (rms >= lo) & (rms <= hi) & psf_ok

    def refusal(self, background_rms, psf_fwhm_arcsec: float) -> str | None:
        """Why an input lies wholly outside the domain (its PSF, or the median noise of its stamps, beyond the
        refusal factors), or None.

        Parameters
        ----------
        background_rms : (N,) float array
            The stamps' background rms per pixel, e-/s.
        psf_fwhm_arcsec : float
            FWHM of their PSF, arcsec.
        """
        (f_lo, f_hi), (r_lo, r_hi) = self.psf_fwhm_arcsec, self.background_rms
        if not f_lo / REFUSE_PSF_FACTOR <= psf_fwhm_arcsec <= f_hi * REFUSE_PSF_FACTOR:
            return (f"the PSF's FWHM is {psf_fwhm_arcsec:.3f}″ but the models were trained for "
                    f"{f_lo:.3f}–{f_hi:.3f}″")
        rms = np.asarray(background_rms, float)
        median = float(np.nanmedian(rms)) if np.isfinite(rms).any() else np.nan
        if np.isfinite(median) and not r_lo / REFUSE_NOISE_FACTOR <= median <= r_hi * REFUSE_NOISE_FACTOR:
            return (f"the stamps' median background rms is {median:.4g} e-/s per pixel but the models were trained "
                    f"for {r_lo:.4g}–{r_hi:.4g}")
        return None


def galaxy_ranges(mag, re_arcsec, background_rms, zero_point: float) -> dict:
    """The :class:`TrainingDomain` galaxy ranges of a training set's galaxies (not its stars): the 0.5-99.5% range
    of their magnitudes, of their flux over their stamps' background rms and of their radii (the extreme 0.5%
    do not widen it, as with the noise), widened by :data:`MAG_TOLERANCE` and :data:`SIZE_TOLERANCE`.

    Parameters
    ----------
    mag : (N,) float array
        True total AB magnitudes.
    re_arcsec : (N,) float array
        True semi-major half-light radii (a bulge + disk's total), arcsec.
    background_rms : (N,) float array
        Background rms per pixel of each galaxy's stamp, e-/s.
    zero_point : float
        AB magnitude of 1 e-/s.

    Returns
    -------
    dict
        ``brightest_mag_ab``, ``faintest_flux_to_rms``, ``re_arcsec``: keywords of :class:`TrainingDomain`.
    """
    mag, re, rms = (np.asarray(a, float) for a in (mag, re_arcsec, background_rms))
    flux_to_rms = mag_to_flux(mag, zero_point) / rms
    re_lo, re_hi = np.quantile(re, [0.005, 0.995])
    return {"brightest_mag_ab": float(np.quantile(mag, 0.005) - MAG_TOLERANCE),
            "faintest_flux_to_rms": float(np.quantile(flux_to_rms, 0.005) * 10 ** (-0.4 * MAG_TOLERANCE)),
            "re_arcsec": (float(re_lo * (1 - SIZE_TOLERANCE)), float(re_hi * (1 + SIZE_TOLERANCE)))}


def training_noise_ratio(card: dict, kernel_fwhm_px: float) -> float:
    """The smoothed-noise ratio (:func:`galsurvey.detect.noise.expected_ratio`) of a model's training noise, for a
    detection kernel of ``kernel_fwhm_px``: from the pixel correlation its card's ``noise`` records
    (``correlation``), else from galsurvey's noise model as the card gives it (``correlated``,
    ``correlation_radius_px``, the default radius where a card does not say: cards made before 2026-12-23)."""
    from ..config import NoiseModel
    from ..detect.noise import expected_ratio
    from ..sim.noise import correlation_function

    noise = card["noise"]
    if "correlation" in noise:
        return expected_ratio(np.asarray(noise["correlation"], float), kernel_fwhm_px)
    model = NoiseModel(correlated=bool(noise.get("correlated", True)),
                       correlation_radius_px=int(noise.get("correlation_radius_px", NoiseModel.correlation_radius_px)))
    return expected_ratio(correlation_function(model), kernel_fwhm_px)


def noise_correlation(measured: float, trained: float) -> dict:
    """An input's smoothed-noise ratio beside the training noise's, and a warning where they differ by more than
    :data:`NOISE_CORRELATION_TOLERANCE` (None where they agree, or ``measured`` is NaN: not measurable).

    Returns
    -------
    dict
        ``measured``, ``trained`` (floats, ``measured`` None if NaN) and ``warning`` (str or None), as run.json,
        the catalog's and measure's metadata record it.
    """
    if not np.isfinite(measured):
        return {"measured": None, "trained": trained, "warning": None}
    factor = measured / trained
    warning = None
    if abs(factor - 1) > NOISE_CORRELATION_TOLERANCE:
        size = "small" if factor > 1 else "large"
        warning = (f"the noise is correlated {'more' if factor > 1 else 'less'} than the models' training noise "
                   f"(smoothing leaves {measured:.3f} of its rms, of the training noise's {trained:.3f}): the CNN's "
                   f"uncertainties assume the training noise's correlation and may be about "
                   f"{max(factor, 1 / factor):.2f}x too {size} (from the correlation alone); galsurvey "
                   f"noise-correlation MOSAIC -o corr.fits measures it, to train models on such noise "
                   f"(noise.correlation_file)")
    return {"measured": float(measured), "trained": float(trained), "warning": warning}


def disagreement(columns: dict) -> np.ndarray:
    """Where each single Sérsic's refined fit disagrees with the CNN.

    Only the galaxies the CNN calls ``sersic`` are judged: a bulge + disk has no single-Sérsic answer to agree on
    (on other code's bulge + disk stamps at 0.5 × Wide, a PSF the CNN knows, 27% of them "disagreed").

    Parameters
    ----------
    columns : dict of (N,) arrays
        ``cnn_<p>``, ``cnn_<p>_err``, ``ref_<p>`` for p in mag, re, n, q, ``ref_status`` and ``class``
        (:func:`galsurvey.infer.infer`'s columns).

    Returns
    -------
    (N,) float array
        1 where a converged refined fit lies beyond :data:`DISAGREEMENT_SIGMA` times the CNN's error from the
        CNN's answer in any of the four, 0 where it lies within in all, NaN where no refined fit converged or the
        CNN does not call the galaxy ``sersic``.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        pulls = np.stack([np.abs(np.asarray(columns[f"ref_{p}"], float) - np.asarray(columns[f"cnn_{p}"], float))
                          / np.asarray(columns[f"cnn_{p}_err"], float) for p in ("mag", "re", "n", "q")])
        beyond = (pulls > DISAGREEMENT_SIGMA).any(axis=0).astype(float)
    converged = (np.asarray(columns["ref_status"], object) == "converged") & np.isfinite(pulls).all(axis=0)
    return np.where(converged & (np.asarray(columns["class"], object) == "sersic"), beyond, np.nan)


def write_card_domain(model_dir, galaxies_from=None) -> dict:
    """Write the domain into a model card: for a card that has none (a model made before cards recorded it) its
    training condition's, else the one it has, and in either the galaxy ranges of a store of its training
    galaxies' population (an existing domain is kept, not rebuilt: its ranges were measured on the training set).

    Parameters
    ----------
    model_dir : path-like
        A model directory (``model.pt`` + ``model_card.json``).
    galaxies_from : path-like, optional
        A stamp or cutout store drawn as the model's training set was (the same simulator configuration): its
        truth gives the galaxy ranges (:func:`galaxy_ranges`). Without it the card keeps those it has.

    Returns
    -------
    dict
        The ``domain`` entry written.
    """
    import dataclasses
    import json
    from pathlib import Path

    path = Path(model_dir) / "model_card.json"
    card = json.loads(path.read_text())
    domain = TrainingDomain.from_card(card)
    if galaxies_from is not None:
        from ..io.stamps import open_stamps

        stamps = open_stamps(galaxies_from)
        truth = stamps.truth()
        galaxies = truth[truth["model"] != "star"]
        re = galaxies["re"] if "re" in galaxies else galaxies["total_re"]  # a bulge + disk store: the total
        rms = galaxies["background_rms"] if "background_rms" in galaxies else stamps.attrs["noise"]["background_rms"]
        domain = dataclasses.replace(domain, **galaxy_ranges(galaxies["mag"], re, rms, stamps.zero_point))
    card["domain"] = domain.to_dict()
    path.write_text(json.dumps(card, indent=2) + "\n")
    return card["domain"]


if __name__ == "__main__":  # python -m galsurvey.nets.domain MODEL_DIR ... [--galaxies-from STORE]
    import argparse

    parser = argparse.ArgumentParser(prog="python -m galsurvey.nets.domain",
                                     description="Write the training domain into model cards.")
    parser.add_argument("model_dirs", nargs="+")
    parser.add_argument("--galaxies-from", help="a store drawn as the training set was: its galaxies' ranges")
    args = parser.parse_args()
    for directory in args.model_dirs:
        print(directory, write_card_domain(directory, args.galaxies_from))
