"""The figures of a run's report, each drawn from the run's outputs into a PNG file."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import zarr

from ..conventions import mag_to_flux
from ..io.mosaic import open_mosaic
from ..moments import weighted_centroids

__all__ = ["figure_baseline", "figure_distributions", "figure_gallery", "figure_overview"]

OVERVIEW_PX = 1200
GALLERY = 8


def _overview(run: dict, max_px: int = OVERVIEW_PX) -> tuple[np.ndarray, int]:
    """The mosaic block-averaged to at most ``max_px`` a side, read band by band; and the factor."""
    m = run["input"]["mosaic"]
    image = open_mosaic(m["path"], hdu=m["hdu"])
    f = max(1, -(-max(image.nx, image.ny) // max_px))
    ny, nx = image.ny // f, image.nx // f
    out = np.zeros((ny, nx), np.float32)
    for j in range(ny):
        band = image.read(0, j * f, nx * f, (j + 1) * f)
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # all-NaN blocks
            out[j] = np.nanmean(band.reshape(f, nx, f), axis=(0, 2))
    return out, f


def figure_overview(run, cat, path: Path) -> None:
    """The detections, as circles, over the mosaic block-averaged to at most ``OVERVIEW_PX`` a side.

    Parameters
    ----------
    run : dict
        The run's run.json (its ``input.mosaic`` path and HDU are read).
    cat : pandas.DataFrame
        The catalog, with the centroids ``x, y`` (0-based mosaic pixels).
    path : Path
        The PNG file to write.
    """
    import matplotlib.pyplot as plt

    image, f = _overview(run)
    fig, ax = plt.subplots(figsize=(8, 8 * image.shape[0] / max(image.shape[1], 1) + 0.5))
    lo, hi = np.nanpercentile(image, [5, 99.5]) if np.isfinite(image).any() else (0, 1)
    ax.imshow(image, origin="lower", cmap="gray_r", vmin=lo, vmax=hi, interpolation="nearest")
    ax.scatter((cat.x + 0.5) / f - 0.5, (cat.y + 0.5) / f - 0.5, s=4, facecolors="none", edgecolors="tab:red",
               linewidths=0.4)
    ax.set_title(f"{len(cat)} detections (image averaged in {f}x{f} blocks)")
    ax.set_xlabel(f"x / {f} (pixels)")
    ax.set_ylabel(f"y / {f} (pixels)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure_distributions(cat, path: Path) -> None:
    """Histograms of the Kron magnitude and the CNN's ``mag, re`` (log), ``n, q, pa`` over the catalog.

    Parameters
    ----------
    cat : pandas.DataFrame
        The catalog, with the ``mag_kron`` and ``cnn_*`` columns.
    path : Path
        The PNG file to write.
    """
    import matplotlib.pyplot as plt

    keys = [("mag_kron", "Kron magnitude (AB)"), ("cnn_mag", "CNN magnitude (AB)"), ("cnn_re", "CNN Re (arcsec)"),
            ("cnn_n", "CNN Sérsic n"), ("cnn_q", "CNN q"), ("cnn_pa", "CNN PA (deg)")]
    fig, axes = plt.subplots(2, 3, figsize=(11, 6))
    for ax, (key, label) in zip(axes.flat, keys, strict=True):
        values = cat[key].dropna().to_numpy()
        if key == "cnn_re":
            values = np.log10(values[values > 0])
            label = "log10 " + label
        ax.hist(values, bins=40, color="tab:blue")
        ax.set_xlabel(label)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def figure_baseline(cat, path: Path) -> bool:
    """The CNN's ``mag, re, n, q`` against the classical fit's, for the fitted objects.

    Parameters
    ----------
    cat : pandas.DataFrame
        The catalog, with ``fit_status`` and the ``cnn_*`` and ``fit_*`` columns.
    path : Path
        The PNG file to write.

    Returns
    -------
    bool
        False (and nothing written) if no object has a classical fit.
    """
    import matplotlib.pyplot as plt

    fitted = cat[cat.fit_status.notna() & cat.fit_mag.notna()]
    if fitted.empty:
        return False
    fig, axes = plt.subplots(1, 4, figsize=(14, 3.6))
    for ax, key in zip(axes, ("mag", "re", "n", "q"), strict=True):
        a, b = fitted[f"fit_{key}"], fitted[f"cnn_{key}"]
        ax.scatter(a, b, s=5, alpha=0.6)
        lo, hi = np.nanmin([a.min(), b.min()]), np.nanmax([a.max(), b.max()])
        ax.plot([lo, hi], [lo, hi], color="k", lw=0.8)
        if key == "re":
            ax.set_xscale("log")
            ax.set_yscale("log")
        ax.set_xlabel(f"classical fit {key}")
        ax.set_ylabel(f"CNN {key}")
    fig.suptitle(f"CNN against the classical fit ({len(fitted)} fitted objects)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


def figure_gallery(outdir: Path, cat, run: dict, path: Path) -> bool:
    """Cutouts of up to ``GALLERY`` unflagged objects, bright to faint, with the CNN's PSF-convolved model and
    the residual.

    Parameters
    ----------
    outdir : Path
        The run's output directory (its cutouts.zarr is read).
    cat : pandas.DataFrame
        The catalog, with ``flags``, ``cutout_index`` and the ``cnn_*`` columns.
    run : dict
        The run's run.json (its zero point and pixel scale are read).
    path : Path
        The PNG file to write.

    Returns
    -------
    bool
        False (and nothing written) if no unflagged object has a CNN magnitude.
    """
    import matplotlib.pyplot as plt

    from ..nets.render import render_sersic  # torch: imported where a report is drawn, not with the driver

    good = cat[cat.cnn_mag.notna() & (cat["flags"] == 0)].sort_values("cnn_mag")
    if good.empty:
        return False
    pick = good.iloc[np.linspace(0, len(good) - 1, min(GALLERY, len(good))).astype(int)]
    group = zarr.open_group(outdir / "cutouts.zarr", mode="r")
    images = np.stack([group["images"][int(i)] for i in pick.cutout_index])
    psf = np.asarray(group["psf"][...])
    zp, scale = run["input"]["zero_point"], run["input"]["pixel_scale_arcsec"]
    x, y = weighted_centroids(images)
    models = render_sersic(x=x, y=y, flux=mag_to_flux(pick.cnn_mag.to_numpy(), zp),
                           re_px=pick.cnn_re.to_numpy() / scale, n=pick.cnn_n.to_numpy(), q=pick.cnn_q.to_numpy(),
                           pa_deg=pick.cnn_pa.to_numpy(), psf=psf, size=images.shape[-1]).numpy()
    fig, axes = plt.subplots(3, len(pick), figsize=(1.6 * len(pick), 5.2), squeeze=False)
    for k, row in enumerate(pick.itertuples()):
        lim = np.nanpercentile(images[k], 99.5)
        noise = 1.4826 * np.nanmedian(np.abs(images[k] - np.nanmedian(images[k])))
        # Data and model on one grey scale; the residual in units of the noise, ±5 sigma.
        panels = ((images[k], "data", "gray_r", -0.1 * lim, lim), (models[k], "CNN model", "gray_r", -0.1 * lim, lim),
                  (images[k] - models[k], "residual (±5σ)", "RdBu_r", -5 * noise, 5 * noise))
        for r, (img, label, cmap, lo, hi) in enumerate(panels):
            ax = axes[r, k]
            ax.imshow(img, origin="lower", cmap=cmap, vmin=lo, vmax=hi)
            ax.set_xticks([])
            ax.set_yticks([])
            if k == 0:
                ax.set_ylabel(label)
        axes[0, k].set_title(f"{row.cnn_mag:.1f} mag, n={row.cnn_n:.1f}", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True
