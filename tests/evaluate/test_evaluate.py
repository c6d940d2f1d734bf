"""Evaluation against the truth: bulge + disk metrics, the classifier's scores, catalog matching."""

import numpy as np
import pandas as pd
import pytest

from galsurvey.evaluate import evaluate, evaluate_classes, match_catalog


@pytest.mark.e2e
def test_evaluate_bulge_disk_and_classes(measured, mixed_stores, tmp_path):
    report = evaluate(measured["bd_val"], mixed_stores / "bd_val" / "truth.parquet", tmp_path / "bd")
    assert report["model"] == "bulge-disk" and report["methods"] == ["fit", "cnn", "ref"]
    assert {"cnn_bt", "fit_bulge_re", "cnn_total_re", "ref_bt", "ref_total_re"} <= set(report["overall"])
    assert (tmp_path / "bd" / "bulge_disk_true_vs_predicted.png").stat().st_size > 10_000
    pairs = [(measured[n], mixed_stores / n / "truth.parquet") for n in ("bd_val", "sersic_val", "star_val")]
    classes = evaluate_classes(pairs, tmp_path / "classes")
    assert sum(classes["confusion"]["star"].values()) == 3
    assert classes["star_vs_galaxy"]["all"]["n"] == 9
    assert {"cnn", "ref", "fit"} <= set(classes["sersic_vs_bulge_disk"])
    assert (tmp_path / "classes" / "classes.md").read_text().startswith("Confusion matrix")


def test_match_catalog_pairs_each_detection_once():
    truth = pd.DataFrame({"x": [10.0, 10.5, 50.0], "y": [10.0, 10.0, 50.0]})
    catalog = pd.DataFrame({"x": [10.4, 80.0], "y": [10.0, 80.0], "cnn_mag": [20.0, 21.0]})
    m = match_catalog(catalog, truth)
    assert m.matched.tolist() == [False, True, False]
    assert m.cnn_mag_det[1] == 20.0 and np.isnan(m.cnn_mag_det[0])
