"""Conventions of galsurvey, written once, and the only conversions between them.

Every table, store and function of galsurvey uses these conventions:

* **Magnitude** ``mag``: AB magnitude of the *total* (untruncated) model flux,
  ``mag = zero_point - 2.5 log10(flux)`` with ``flux`` in e-/s.
* **Radius** ``re``: half-light radius along the **semi-major axis**, in arcsec. GalSim's
  ``half_light_radius`` of a sheared profile is the *circularized* radius
  ``re * sqrt(q)`` (``shear`` preserves area).
* **Axis ratio** ``q = b/a`` in (0, 1]. Imfit and GALFIT-style tools use the ellipticity
  ``ell = 1 - q``.
* **Position angle** ``pa`` in degrees, in [0, 180), counter-clockwise from the +y image
  axis (GALFIT/Imfit convention). On a north-up, east-left image this is east of north.
  GalSim's ``beta`` and photutils' ``orientation`` are counter-clockwise from +x, so
  ``beta = pa + 90``.
* **Pixels**: 0-based NumPy coordinates, ``x`` = column, ``y`` = row; the centre of pixel
  ``[j, i]`` is at ``(x, y) = (i, j)``. GalSim images here are 1-based (``x_galsim = x + 1``)
  and so is Imfit.
* **Bulge + disk total radius** ``total_re``: the semi-major axis of the ellipse with the
  disk's ``q`` and ``pa`` that holds half of the summed (unconvolved, untruncated) light
  (:func:`bulge_disk_total_re`).
* **Stamps** are ``STAMP_SIZE`` square; their nominal centre is pixel
  ``(STAMP_CENTER, STAMP_CENTER) = (64, 64)``, the pixel a cutout is centred on.
"""

import numpy as np
from scipy.special import gammainc, gammaincinv

__all__ = [
    "ASINH_SCALE",
    "CLASSES",
    "SERSIC_PARAMETERS",
    "STAMP_CENTER",
    "STAMP_SIZE",
    "bulge_disk_total_re",
    "bulge_disk_total_re_many",
    "flux_to_mag",
    "galsim_beta_deg_to_pa",
    "imfit_to_sersic",
    "mag_to_flux",
    "pa_to_galsim_beta_deg",
    "photutils_orientation_to_pa",
    "re_circularized",
    "re_semimajor",
    "sersic_to_imfit",
    "wrap_pa",
    "wrap_pa_difference",
]

STAMP_SIZE = 128
STAMP_CENTER = STAMP_SIZE // 2
#: Softening of the networks' input stretch ``asinh(image / ASINH_SCALE)``, e-/s per pixel (about twice the
#: CANDELS-Wide rms); the condition vector gives the noise against it (galsurvey.nets.conditions).
ASINH_SCALE = 0.01

#: The single-Sérsic parameters every table and method reports, in this order.
SERSIC_PARAMETERS = ("mag", "re", "n", "q", "pa")
#: The morphological classes of the ``class`` column, in the order of the classifier's logits.
CLASSES = ("star", "sersic", "bulge_disk")


def mag_to_flux(mag, zero_point: float):
    """Total flux in e-/s of an AB magnitude ``mag`` for the given zero point.

    Parameters
    ----------
    mag : float or array
        AB magnitude(s) of the total flux.
    zero_point : float
        AB magnitude of 1 e-/s.

    Returns
    -------
    float or array
        The flux in e-/s, of ``mag``'s shape.
    """
    return 10.0 ** (-0.4 * (np.asarray(mag, dtype=float) - zero_point))


def flux_to_mag(flux, zero_point: float):
    """AB magnitude of a flux in e-/s; NaN where the flux is not positive.

    Parameters
    ----------
    flux : float or array
        Total flux(es), e-/s.
    zero_point : float
        AB magnitude of 1 e-/s.

    Returns
    -------
    ndarray
        The AB magnitude(s), of ``flux``'s shape (0-d for a scalar).
    """
    flux = np.asarray(flux, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(flux > 0, zero_point - 2.5 * np.log10(flux), np.nan)


def wrap_pa(pa_deg):
    """Position angle(s) wrapped into [0, 180) degrees.

    Parameters
    ----------
    pa_deg : float or array
        Position angle(s), degrees (any range).
    """
    return np.mod(np.asarray(pa_deg, dtype=float), 180.0)


def wrap_pa_difference(dpa_deg):
    """A difference of position angles wrapped into [-90, 90) degrees.

    Parameters
    ----------
    dpa_deg : float or array
        Difference(s) of position angles, degrees (any range).
    """
    return np.mod(np.asarray(dpa_deg, dtype=float) + 90.0, 180.0) - 90.0


def pa_to_galsim_beta_deg(pa_deg):
    """GalSim ``beta`` (degrees, counter-clockwise from +x) of our ``pa`` (from +y).

    Parameters
    ----------
    pa_deg : float or array
        Position angle(s), degrees counter-clockwise from +y.

    Returns
    -------
    float or array
        ``beta`` in [0, 180) degrees.
    """
    return wrap_pa(np.asarray(pa_deg, dtype=float) + 90.0)


def galsim_beta_deg_to_pa(beta_deg):
    """Our ``pa`` of a GalSim ``beta`` or photutils-style angle from +x, in degrees.

    Parameters
    ----------
    beta_deg : float or array
        Angle(s), degrees counter-clockwise from +x.

    Returns
    -------
    float or array
        ``pa`` in [0, 180) degrees, counter-clockwise from +y.
    """
    return wrap_pa(np.asarray(beta_deg, dtype=float) - 90.0)


photutils_orientation_to_pa = galsim_beta_deg_to_pa
"""photutils ``orientation`` (degrees from +x, counter-clockwise) to our ``pa``."""


def re_circularized(re_semimajor_arcsec, q):
    """Circularized half-light radius ``re * sqrt(q)`` (GalSim's ``half_light_radius``).

    Parameters
    ----------
    re_semimajor_arcsec : float or array
        Semi-major-axis half-light radius, arcsec.
    q : float or array
        Axis ratio b/a.
    """
    return np.asarray(re_semimajor_arcsec, dtype=float) * np.sqrt(q)


def re_semimajor(re_circularized_arcsec, q):
    """Semi-major-axis half-light radius from the circularized one.

    Parameters
    ----------
    re_circularized_arcsec : float or array
        Circularized half-light radius ``re * sqrt(q)``, arcsec.
    q : float or array
        Axis ratio b/a.
    """
    return np.asarray(re_circularized_arcsec, dtype=float) / np.sqrt(q)


def sersic_to_imfit(*, x, y, mag, re_arcsec, n, q, pa_deg, zero_point, pixel_scale_arcsec):
    """Imfit ``Sersic`` parameters of a Sérsic in our conventions.

    Returns a dict with Imfit's names: ``X0, Y0`` (1-based pixels), ``PA`` (degrees from +y,
    the same as ours), ``ell = 1 - q``, ``n``, ``r_e`` (semi-major, pixels) and ``I_e``
    (surface brightness at ``r_e`` in e-/s/pixel, so the total flux gives ``mag``).

    Parameters
    ----------
    x, y : float
        Centre, 0-based pixels.
    mag : float
        AB magnitude of the total flux.
    re_arcsec : float
        Semi-major-axis half-light radius, arcsec.
    n : float
        Sérsic index.
    q : float
        Axis ratio b/a.
    pa_deg : float
        Position angle, degrees counter-clockwise from +y.
    zero_point : float
        AB magnitude of 1 e-/s.
    pixel_scale_arcsec : float
        Pixel scale, arcsec/pixel.
    """
    from scipy.special import gamma, gammaincinv

    r_e_px = re_arcsec / pixel_scale_arcsec
    b_n = gammaincinv(2.0 * n, 0.5)
    total = mag_to_flux(mag, zero_point)
    # Total flux of an elliptical Sérsic: 2 pi q r_e^2 I_e n e^b b^-2n Gamma(2n).
    norm = 2.0 * np.pi * q * r_e_px**2 * n * np.exp(b_n) * b_n ** (-2.0 * n) * gamma(2.0 * n)
    return {
        "X0": x + 1.0,
        "Y0": y + 1.0,
        "PA": float(wrap_pa(pa_deg)),
        "ell": 1.0 - q,
        "n": n,
        "I_e": float(total / norm),
        "r_e": r_e_px,
    }


def imfit_to_sersic(params: dict, *, zero_point, pixel_scale_arcsec):
    """Inverse of :func:`sersic_to_imfit`: our ``x, y, mag, re_arcsec, n, q, pa_deg``.

    Parameters
    ----------
    params : dict
        Imfit ``Sersic`` parameters ``X0, Y0, PA, ell, n, I_e, r_e`` (as :func:`sersic_to_imfit` returns).
    zero_point : float
        AB magnitude of 1 e-/s.
    pixel_scale_arcsec : float
        Pixel scale, arcsec/pixel.

    Returns
    -------
    dict
        ``x, y`` (0-based pixels), ``mag`` (AB), ``re_arcsec`` (semi-major), ``n``, ``q`` and ``pa_deg``
        (in [0, 180), from +y).
    """
    from scipy.special import gamma, gammaincinv

    q = 1.0 - params["ell"]
    n = params["n"]
    r_e_px = params["r_e"]
    b_n = gammaincinv(2.0 * n, 0.5)
    total = params["I_e"] * 2.0 * np.pi * q * r_e_px**2 * n * np.exp(b_n) * b_n ** (-2.0 * n) * gamma(2.0 * n)
    return {
        "x": params["X0"] - 1.0,
        "y": params["Y0"] - 1.0,
        "mag": float(flux_to_mag(total, zero_point)),
        "re_arcsec": r_e_px * pixel_scale_arcsec,
        "n": n,
        "q": q,
        "pa_deg": float(wrap_pa(params["PA"])),
    }


def _ellipse_rays(q, pa_deg, q_ap, pa_ap_deg, n_phi: int):
    """Rays of aperture ellipses of shape (q_ap, pa_ap) through Sérsics of shape (q, pa): per ray the elliptical
    radius ``g`` of its unit point in the Sérsic's frame and the share of the Sérsic's light its wedge spans,
    both (..., n_phi) for (...) shaped arguments."""
    q, q_ap = np.asarray(q, dtype=float)[..., None], np.asarray(q_ap, dtype=float)[..., None]
    dpa = np.deg2rad(np.asarray(pa_deg, dtype=float) - np.asarray(pa_ap_deg, dtype=float))[..., None]

    def galaxy_frame(phi):
        # Point of the unit aperture ellipse (major axis along +y) in the galaxy's frame.
        u, v = q_ap * np.cos(phi), np.sin(phi)
        return u * np.cos(dpa) + v * np.sin(dpa), -u * np.sin(dpa) + v * np.cos(dpa)

    # In the galaxy's circularized frame (x/q, y) the isophotes are circles and equal angles
    # hold equal light; weight each aperture ray by the circularized angle it spans.
    edges = np.linspace(0.0, 2 * np.pi, n_phi + 1)
    xe, ye = galaxy_frame(edges)
    share = np.diff(np.unwrap(np.arctan2(ye, xe / q), axis=-1), axis=-1) / (2 * np.pi)
    x, y = galaxy_frame(0.5 * (edges[1:] + edges[:-1]))
    return np.sqrt((x / q) ** 2 + y**2), share


def _enclosed_fraction_in_ellipse(radius, *, re, n, q, pa_deg, q_ap, pa_ap_deg, n_phi=180):
    """Fraction of a Sérsic's light inside ellipses of semi-major ``radius`` and shape (q_ap, pa_ap).

    Integrates along rays of the aperture ellipse: in the direction at angle phi the ray
    meets the Sérsic's own isophote of elliptical radius ``radius * g(phi)``; the light in
    the wedge is the Sérsic's enclosed-light function there.
    """
    b = gammaincinv(2.0 * n, 0.5)
    g, share = _ellipse_rays(q, pa_deg, q_ap, pa_ap_deg, n_phi)
    r = np.multiply.outer(np.atleast_1d(radius), g) / re
    return np.sum(gammainc(2.0 * n, b * r ** (1.0 / n)) * share, axis=-1)


def bulge_disk_total_re(p: dict) -> float:
    """Total half-light radius of a bulge + disk, arcsec.

    Defined as the semi-major axis of the ellipse, with the disk's axis ratio and position
    angle, that holds half of the total (unconvolved, untruncated) light.

    Parameters
    ----------
    p : dict
        Bulge + disk parameters: ``bt`` (bulge-to-total flux ratio) and, for ``c`` in bulge, disk,
        ``{c}_re`` (semi-major, arcsec), ``{c}_n``, ``{c}_q`` and ``{c}_pa`` (degrees from +y).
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


def bulge_disk_total_re_many(p: dict, gradient: bool = False, n_phi: int = 180):
    """:func:`bulge_disk_total_re` of many galaxies at once (bisection in log radius, to 1e-7 relative), and its
    derivatives with respect to B/T and the components' radii, n and shapes (implicit derivatives of the enclosed
    light).

    Parameters
    ----------
    p : dict of (N,) arrays
        As for :func:`bulge_disk_total_re`.
    gradient : bool
        Also return the derivatives.
    n_phi : int
        Rays of the bulge's angular integral (the disk's ellipse is the aperture: no integral there).

    Returns
    -------
    (N,) float array, or with ``gradient`` the pair of it and a dict of (N,) arrays ``d total_re / d x`` for ``x``
    in ``bt, bulge_re, disk_re, bulge_n, bulge_q, disk_q`` and, per degree, ``bulge_pa, disk_pa``
    """
    p = {k: np.asarray(v, dtype=float) for k, v in p.items()}

    def rays(**changed):  # the bulge's rays through the disk's ellipse (with some of the four shapes changed)
        shape = {k: p[k] for k in ("bulge_q", "bulge_pa", "disk_q", "disk_pa")} | changed
        g, share = _ellipse_rays(shape["bulge_q"], shape["bulge_pa"], shape["disk_q"], shape["disk_pa"], n_phi)
        return g / p["bulge_re"][:, None], share

    base_rays = rays()

    def bulge_light(radius, n=p["bulge_n"], ray=base_rays):  # the bulge's share inside the ellipse
        (g, share), n = ray, n[:, None]
        return np.sum(gammainc(2.0 * n, gammaincinv(2.0 * n, 0.5) * (radius[:, None] * g) ** (1.0 / n)) * share, -1)

    def disk_light(radius):
        n = p["disk_n"]
        return gammainc(2.0 * n, gammaincinv(2.0 * n, 0.5) * (radius / p["disk_re"]) ** (1.0 / n))

    bt = p["bt"]
    lo = np.full(len(bt), np.log(1e-4))
    hi = np.log(20.0 * np.maximum(p["bulge_re"], p["disk_re"]))
    for _ in range(36):
        mid = 0.5 * (lo + hi)
        radius = np.exp(mid)
        inside = bt * bulge_light(radius) + (1.0 - bt) * disk_light(radius) > 0.5
        hi, lo = np.where(inside, mid, hi), np.where(inside, lo, mid)
    total = np.exp(0.5 * (lo + hi))
    if not gradient:
        return total
    # At the solution L(R) = bt B(R) + (1 - bt) D(R) = 1/2; dR/dθ = -(dL/dθ) / (dL/dR). B depends on R / re_b,
    # D on R / re_d, so d/d ln re = -d/d ln R for each component's own term. The shapes move the bulge's light
    # through the aperture, the disk's own ellipse (the disk's light in it does not change); B depends on the
    # two PAs through their difference only.
    h = 1e-4
    bulge, disk = bulge_light(total), disk_light(total)
    d_bulge = (bulge_light(total * (1 + h)) - bulge) / h  # d B / d ln R
    d_disk = (disk_light(total * (1 + h)) - disk) / h
    slope = bt * d_bulge + (1 - bt) * d_disk  # d L / d ln R
    dn = h * p["bulge_n"]
    partial = {"bt": bulge - disk, "bulge_re": -bt * d_bulge / p["bulge_re"],
               "disk_re": -(1 - bt) * d_disk / p["disk_re"],
               "bulge_n": bt * (bulge_light(total, p["bulge_n"] + dn) - bulge) / dn}
    for key in ("bulge_q", "disk_q", "bulge_pa"):  # per unit of q, per degree
        step = h if key.endswith("_q") else 1e-2
        partial[key] = bt * (bulge_light(total, ray=rays(**{key: p[key] + step})) - bulge) / step
    partial["disk_pa"] = -partial["bulge_pa"]
    with np.errstate(divide="ignore", invalid="ignore"):
        return total, {k: -total * v / slope for k, v in partial.items()}
