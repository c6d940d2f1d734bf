"""GalSim profiles of our galaxies, built from parameters in our conventions.

This is the only place that turns ``(mag, re, n, q, pa)`` into GalSim objects, using the
conversions of :mod:`galsurvey.conventions` (semi-major -> circularized radius, PA from +y
-> ``beta`` from +x).
"""

from __future__ import annotations

import galsim
import numpy as np

from ..conventions import mag_to_flux, pa_to_galsim_beta_deg, re_circularized

__all__ = ["bulge_disk_profile", "sersic_profile"]

#: Shared GalSim settings: default accuracy, but large FFTs allowed for big n = 6 galaxies.
GSPARAMS = galsim.GSParams(maximum_fft_size=16384)


def sersic_profile(*, mag, re_arcsec, n, q, pa_deg, zero_point) -> galsim.GSObject:
    """An untruncated elliptical Sérsic whose total flux (e-/s) gives ``mag``.

    Parameters
    ----------
    mag : float
        Total AB magnitude.
    re_arcsec : float
        Semi-major half-light radius, arcsec (GalSim gets the circularized ``re * sqrt(q)``).
    n : float
        Sérsic index, within GalSim's [0.3, 6.2].
    q : float
        Axis ratio b/a.
    pa_deg : float
        Position angle, degrees counter-clockwise from +y (GalSim gets ``beta = pa + 90``).
    zero_point : float
        AB magnitude of 1 e-/s.

    Returns
    -------
    galsim.GSObject
        Centred on the origin, in arcsec.
    """
    flux = float(mag_to_flux(mag, zero_point))
    profile = galsim.Sersic(n=float(n), half_light_radius=float(re_circularized(re_arcsec, q)),
                            flux=flux, gsparams=GSPARAMS)
    return profile.shear(q=float(q), beta=float(pa_to_galsim_beta_deg(pa_deg)) * galsim.degrees)


def bulge_disk_profile(p: dict, zero_point: float) -> galsim.GSObject:
    """Sum of a bulge and a disk Sérsic (``p`` holds the keys of :func:`~galsurvey.sim.priors.draw_bulge_disk`).

    A component with zero flux is left out.

    Parameters
    ----------
    p : dict
        ``bulge_*`` and ``disk_*`` ``mag`` (AB; inf = no such component), ``re`` (semi-major arcsec), ``n``, ``q``
        and ``pa`` (degrees from +y).
    zero_point : float
        AB magnitude of 1 e-/s.
    """
    parts = [
        sersic_profile(mag=p[f"{c}_mag"], re_arcsec=p[f"{c}_re"], n=p[f"{c}_n"], q=p[f"{c}_q"],
                       pa_deg=p[f"{c}_pa"], zero_point=zero_point)
        for c in ("bulge", "disk")
        if np.isfinite(p[f"{c}_mag"])
    ]
    return parts[0] if len(parts) == 1 else galsim.Add(parts)
