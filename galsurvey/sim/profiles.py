"""GalSim profiles of our galaxies, built from parameters in our conventions.

This is the only place that turns ``(mag, re, n, q, pa)`` into GalSim objects, using the
conversions of :mod:`galsurvey.conventions` (semi-major -> circularized radius, PA from +y
-> ``beta`` from +x).
"""

from __future__ import annotations

import galsim
import numpy as np
from scipy.special import gammainc, gammaincinv

from ..conventions import mag_to_flux, pa_to_galsim_beta_deg, re_circularized

__all__ = ["bulge_disk_profile", "bulge_disk_total_re", "sersic_profile"]

#: Shared GalSim settings: default accuracy, but large FFTs allowed for big n = 6 galaxies.
GSPARAMS = galsim.GSParams(maximum_fft_size=16384)


def sersic_profile(*, mag, re_arcsec, n, q, pa_deg, zero_point) -> galsim.GSObject:
    """An untruncated elliptical Sérsic whose total flux (e-/s) gives ``mag``."""
    flux = float(mag_to_flux(mag, zero_point))
    profile = galsim.Sersic(n=float(n), half_light_radius=float(re_circularized(re_arcsec, q)),
                            flux=flux, gsparams=GSPARAMS)
    return profile.shear(q=float(q), beta=float(pa_to_galsim_beta_deg(pa_deg)) * galsim.degrees)


def bulge_disk_profile(p: dict, zero_point: float) -> galsim.GSObject:
    """Sum of a bulge and a disk Sérsic (``p`` holds the keys of :func:`~galsurvey.sim.priors.draw_bulge_disk`).

    A component with zero flux is left out.
    """
    parts = [
        sersic_profile(mag=p[f"{c}_mag"], re_arcsec=p[f"{c}_re"], n=p[f"{c}_n"], q=p[f"{c}_q"],
                       pa_deg=p[f"{c}_pa"], zero_point=zero_point)
        for c in ("bulge", "disk")
        if np.isfinite(p[f"{c}_mag"])
    ]
    return parts[0] if len(parts) == 1 else galsim.Add(parts)


def _enclosed_fraction_in_ellipse(radius, *, re, n, q, pa_deg, q_ap, pa_ap_deg, n_phi=180):
    """Fraction of a Sérsic's light inside ellipses of semi-major ``radius`` and shape (q_ap, pa_ap).

    Integrates along rays of the aperture ellipse: in the direction at angle phi the ray
    meets the Sérsic's own isophote of elliptical radius ``radius * g(phi)``; the light in
    the wedge is the Sérsic's enclosed-light function there.
    """
    b = gammaincinv(2.0 * n, 0.5)
    dpa = np.deg2rad(pa_deg - pa_ap_deg)

    def galaxy_frame(phi):
        # Point of the unit aperture ellipse (major axis along +y) in the galaxy's frame.
        u, v = q_ap * np.cos(phi), np.sin(phi)
        return u * np.cos(dpa) + v * np.sin(dpa), -u * np.sin(dpa) + v * np.cos(dpa)

    # In the galaxy's circularized frame (x/q, y) the isophotes are circles and equal angles
    # hold equal light; weight each aperture ray by the circularized angle it spans.
    edges = np.linspace(0.0, 2 * np.pi, n_phi + 1)
    xe, ye = galaxy_frame(edges)
    dtheta = np.diff(np.unwrap(np.arctan2(ye, xe / q))) / (2 * np.pi)
    x, y = galaxy_frame(0.5 * (edges[1:] + edges[:-1]))
    g = np.sqrt((x / q) ** 2 + y**2)  # elliptical radius of the ray's unit point
    r = np.multiply.outer(np.atleast_1d(radius), g) / re
    return np.sum(gammainc(2.0 * n, b * r ** (1.0 / n)) * dtheta, axis=-1)


def bulge_disk_total_re(p: dict) -> float:
    """Total half-light radius of a bulge + disk, arcsec.

    Defined as the semi-major axis of the ellipse, with the disk's axis ratio and position
    angle, that holds half of the total (unconvolved, untruncated) light.
    """
    from scipy.optimize import brentq

    weights = {"bulge": p["bt"], "disk": 1.0 - p["bt"]}

    def half_light_gap(radius):
        total = 0.0
        for c, w in weights.items():
            if w > 0:
                total += w * _enclosed_fraction_in_ellipse(
                    radius, re=p[f"{c}_re"], n=p[f"{c}_n"], q=p[f"{c}_q"], pa_deg=p[f"{c}_pa"],
                    q_ap=p["disk_q"], pa_ap_deg=p["disk_pa"])[0]
        return total - 0.5

    hi = 20.0 * max(p["bulge_re"], p["disk_re"])
    return float(brentq(half_light_gap, 1e-4, hi, xtol=1e-6))
