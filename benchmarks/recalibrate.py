"""A one-pass (survey) model's weights with its errors and classes calibrated anew on a validation cutout set.

    python benchmarks/recalibrate.py MODEL_DIR VAL_STORE OUT_DIR [--more-val STORE ...] [--errors-only]

Copies MODEL_DIR's weights to OUT_DIR and writes a card whose ``sigma_scale``, ``sigma_scale_cells``,
``class_temperature`` and ``class_log_prior`` come from galsurvey.nets.train's calibration (per noise × PSF
cell, along the signal and by masking; the class prior that recovers single Sérsics and two-component bulge +
disks equally often) on VAL_STORE (joined with the ``--more-val`` stores), as ``galsurvey train`` makes them at
the end of a training; ``--errors-only`` keeps the card's class temperature and prior. Used to separate the
effect of the calibration from that of training (docs/results.md, "Across depths and PSFs": survey-v1 with the
signal axis, the third stage with the class prior; "The CNN's errors by masking": the shipped card). Not a
test: CI never runs it.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from common import outputs_on

from galsurvey.io.stamps import open_stamps
from galsurvey.nets import train as T
from galsurvey.nets.predict import Predictor


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model_dir", type=Path)
    parser.add_argument("val_store", type=Path)
    parser.add_argument("out_dir", type=Path)
    parser.add_argument("--more-val", type=Path, nargs="+", default=[], help="further validation stores")
    parser.add_argument("--errors-only", action="store_true", help="keep the class temperature and prior")
    args = parser.parse_args()
    predictor = Predictor.load(args.model_dir, bf16=False)
    task, val, outputs = outputs_on(predictor, args.val_store, *args.more_val)
    card = dict(predictor.card)
    card["sigma_scale"] = T.calibrate_sigmas(outputs, val, task)
    card["sigma_scale_cells"] = T.calibrate_sigmas_per_condition(outputs, val, task, card["sigma_scale"])
    # Which cutouts the factors come from (the card's "data" names those of its training's own calibration).
    stores = {s: open_stamps(s) for s in (args.val_store, *args.more_val)}
    card["calibration_stores"] = [{"store": s.name, "seed": st.attrs.get("seed"), "n": len(st)}
                                  for s, st in stores.items()]
    if task.classes and not args.errors_only:
        card["class_temperature"] = T.calibrate_temperature(outputs, val, task)
        card["class_log_prior"] = T.calibrate_class_prior(outputs, val, task, card["class_temperature"])
    args.out_dir.mkdir(parents=True, exist_ok=True)
    shutil.copy(args.model_dir / card["weights"], args.out_dir / card["weights"])
    (args.out_dir / "model_card.json").write_text(json.dumps(card, indent=2) + "\n")
    print(f"wrote {args.out_dir / 'model_card.json'}")


if __name__ == "__main__":
    main()
