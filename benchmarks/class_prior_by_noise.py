"""Would a class prior per depth do better than one prior? The recalls per noise level, at the card's prior and
at the best prior of each level.

    python benchmarks/class_prior_by_noise.py VAL_STORE MODEL_DIR [MODEL_DIR ...]

On the validation cutouts of 18-23 mag (VAL_STORE, e.g. data/cut_val), split by background rms in units of
CANDELS-Wide's, each model's two recalls that ``galsurvey.nets.train.calibrate_class_prior`` balances (single
Sérsics called sersic, bulge + disks of 0.2 <= B/T <= 0.8 called bulge_disk) at the card's ``class_log_prior``,
and at the sersic log-prior that maximizes the smaller of the two within that noise range alone (the same
search, ``nets.train.balanced_sersic_offset``; an upper bound for a per-depth prior: it is chosen on the very
rows it is scored on), and over all ranges (the card's own prior, when calibrated on VAL_STORE). Prints a
markdown table. Not a test: CI never runs it.
"""

from __future__ import annotations

import argparse

import numpy as np
from common import noise_ranges, outputs_on

from galsurvey.nets import train as T
from galsurvey.nets.predict import Predictor
from galsurvey.nets.targets import class_probabilities


def _recalls(chosen, sersic, two, s, b) -> tuple[float, float]:
    return float(np.mean(chosen[sersic] == s)), float(np.mean(chosen[two] == b))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("val_store")
    parser.add_argument("model_dirs", nargs="+")
    args = parser.parse_args()
    print("| model | noise / Wide | single Sérsics | bulge + disks | at the card's prior: sersic / bulge_disk "
          "| best prior of the range | its recalls |")
    print("|---|---|---|---|---|---|---|")
    for model_dir in args.model_dirs:
        predictor = Predictor.load(model_dir, bf16=False)
        card = predictor.card
        task, val, outputs = outputs_on(predictor, args.val_store)
        logits = outputs[:, task.class_offset:].numpy()
        z = logits.astype(np.float64) / card["class_temperature"]
        at_card = class_probabilities(logits, card["class_temperature"], card.get("class_log_prior"),
                                      classes=task.classes).argmax(axis=1)
        s, b = task.classes.index("sersic"), task.classes.index("bulge_disk")
        sersic, two = T.scored_galaxies(val, task)
        card_offset = (card.get("class_log_prior") or {}).get("sersic", 0.0)
        for name, rows in [*noise_ranges(val.background_rms), ("all", np.ones(len(val.labels), bool))]:
            if not (sersic & rows).any() or not (two & rows).any():
                continue
            offset = T.balanced_sersic_offset(z, sersic & rows, two & rows, s, b)
            best = (z + offset * (np.arange(z.shape[1]) == s)).argmax(axis=1)
            here, there = (_recalls(c, sersic & rows, two & rows, s, b) for c in (at_card, best))
            print(f"| {model_dir} | {name} | {np.sum(sersic & rows)} | {np.sum(two & rows)} | "
                  f"{here[0]:.3f} / {here[1]:.3f} (prior {card_offset:+.2f}) | {offset:+.2f} | "
                  f"{there[0]:.3f} / {there[1]:.3f} |")

if __name__ == "__main__":
    main()
