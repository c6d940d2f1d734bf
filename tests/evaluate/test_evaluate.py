"""Evaluation against the truth: bulge + disk metrics, the classifier's scores, catalog matching."""

import numpy as np
import pandas as pd
import pytest

from galsurvey.evaluate import evaluate, evaluate_classes, match_catalog, spurious_detections
from galsurvey.evaluate.metrics import error_stats


@pytest.mark.e2e
def test_evaluate_bulge_disk_and_classes(measured, mixed_stores, tmp_path):
    report = evaluate(measured["bd_val"], mixed_stores / "bd_val" / "truth.parquet", tmp_path / "bd")
    assert report["model"] == "bulge-disk" and report["methods"] == ["fit", "cnn", "ref"]
    assert {"cnn_bt", "fit_bulge_re", "cnn_total_re", "ref_bt", "ref_total_re"} <= set(report["overall"])
    assert (tmp_path / "bd" / "bulge_disk_true_vs_predicted.png").stat().st_size > 10_000
    assert 0 < report["coverage"]["cnn_bt"]["n"] <= report["n"]
    assert " ± " in (tmp_path / "bd" / "metrics.md").read_text().split("Coverage:")[1]
    pairs = [(measured[n], mixed_stores / n / "truth.parquet") for n in ("bd_val", "sersic_val", "star_val")]
    classes = evaluate_classes(pairs, tmp_path / "classes")
    assert sum(classes["confusion"]["star"].values()) == 3
    assert classes["star_vs_galaxy"]["all"]["n"] == 8
    assert {"cnn", "ref", "fit"} <= set(classes["sersic_vs_bulge_disk"])
    assert (tmp_path / "classes" / "classes.md").read_text().startswith("Confusion matrix")


def test_match_catalog_pairs_each_detection_once():
    truth = pd.DataFrame({"x": [10.0, 10.5, 50.0], "y": [10.0, 10.0, 50.0]})
    catalog = pd.DataFrame({"x": [10.4, 80.0], "y": [10.0, 80.0], "cnn_mag": [20.0, 21.0]})
    m = match_catalog(catalog, truth)
    assert m.matched.tolist() == [False, True, False]
    assert m.cnn_mag_det[1] == 20.0 and np.isnan(m.cnn_mag_det[0])


def test_spurious_detections_are_those_far_from_every_true_object_and_the_fragments_counted_by_chance():
    """A 600² px field (0.36 arcmin² at 0.06''): a bright galaxy of re 1'' (reach 10 re = 167 px) in the corner,
    a faint one at (500, 500) and a star. Detections on the star and the faint galaxy are not spurious; of the
    three 80 px or more from every true object, two lie in the bright galaxy's wings, one beyond them."""
    truth = pd.DataFrame({"x": [0.0, 500.0, 300.0], "y": [0.0, 500.0, 100.0], "type": ["sersic", "sersic", "star"],
                          "mag": [19.0, 24.0, 20.0], "re": [1.0, 0.3, 0.0]})
    catalog = pd.DataFrame({"x": [300.0, 503.0, 60.0, 0.0, 300.0], "y": [101.0, 500.0, 60.0, 120.0, 400.0],
                            "mag_kron": [20.0, 24.1, 24.0, 21.0, 26.0]})
    s = spurious_detections(catalog, truth, 600, 600, pixel_scale_arcsec=0.06, mag_range=(18.0, 23.0))
    assert s["n"] == 3 and s["per_arcmin2"] == pytest.approx(3 / 0.36) and s["n_in_range"] == 1
    assert s["near_bright_galaxy"] == pytest.approx(2 / 3) and s["median_bright_distance_px"] == pytest.approx(120.0)
    # The bright galaxy's reach is a quarter circle of 167 px: 6.1% of the field.
    assert s["near_bright_galaxy_by_chance"] == pytest.approx(np.pi * (1.0 / 0.06 * 10) ** 2 / 4 / 600**2, abs=0.01)


def test_a_bias_s_stated_error_is_the_scatter_of_the_bias_from_sample_to_sample():
    """2,000 samples of 150 normal errors (σ 0.1, true bias 0.03): the error each sample states for its bias (the
    median) equals the scatter of the 2,000 biases, and ±2 stated errors hold the true bias in ~95% of samples."""
    rng = np.random.default_rng(12)
    samples = rng.normal(0.03, 0.1, (2000, 150))
    stats = [error_stats(errors, "mag") for errors in samples]
    bias, bias_err = np.array([s["bias"] for s in stats]), np.array([s["bias_err"] for s in stats])
    assert np.median(bias_err) == pytest.approx(np.std(bias), rel=0.05)
    assert np.mean(np.abs(bias - 0.03) <= 2 * bias_err) == pytest.approx(0.954, abs=0.015)
    assert np.isnan(error_stats(np.array([np.nan]), "mag")["bias_err"])
    assert np.isnan(error_stats(np.array([0.1]), "mag")["bias_err"])  # one error says nothing of its scatter
