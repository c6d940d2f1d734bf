"""Would a class prior per depth do better than one prior? The recalls per noise level, at the card's prior and
at the best prior of each level.

    python benchmarks/class_prior_by_noise.py VAL_STORE MODEL_DIR [MODEL_DIR ...]

On the validation cutouts of 18-23 mag (VAL_STORE, e.g. data/cut_val), split by background rms in units of
CANDELS-Wide's, each model's two recalls that ``galsurvey.nets.train.calibrate_class_prior`` balances (single
Sérsics called sersic, bulge + disks of 0.2 <= B/T <= 0.8 called bulge_disk) at the card's ``class_log_prior``,
and at the sersic log-prior that maximizes the smaller of the two within that noise range alone (an upper
bound for a per-depth prior: it is chosen on the very rows it is scored on). Prints a markdown table. Not a
test: CI never runs it.
"""

from __future__ import annotations

import argparse

import numpy as np

from galsurvey.config import PipelineConfig
from galsurvey.evaluate.metrics import COMPONENT_MIN_FRACTION, MAG_BINS
from galsurvey.nets import train as T
from galsurvey.nets.predict import Predictor
from galsurvey.nets.targets import TASKS
from galsurvey.sim.noise import background_rms

#: Noise ranges, in units of the CANDELS-Wide background rms.
NOISE_EDGES = (0.0, 0.7, 1.4, 2.5, 4.0, np.inf)
OFFSETS = np.round(np.linspace(-1.0, 2.0, 61), 3)


def recalls(z, offset, sersic, two, s, b):
    chosen = (z + offset * (np.arange(z.shape[1]) == s)).argmax(axis=1)
    return float(np.mean(chosen[sersic] == s)), float(np.mean(chosen[two] == b))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("val_store")
    parser.add_argument("model_dirs", nargs="+")
    args = parser.parse_args()
    config = PipelineConfig()
    wide = background_rms(config.noise, config.instrument)
    val = None
    print("| model | noise / Wide | single Sérsics | bulge + disks | at the card's prior: sersic / bulge_disk "
          "| best prior of the range | its recalls |")
    print("|---|---|---|---|---|---|---|")
    for model_dir in args.model_dirs:
        predictor = Predictor.load(model_dir, bf16=False)
        task = TASKS[predictor.card["task"]]
        if val is None:
            val = T.load_training_set(args.val_store, task=task)
        outputs = T.evaluate_outputs(predictor.net, val.images, False, conditions=val.condition_vectors)
        z = outputs[:, task.class_offset:].numpy().astype(np.float64) / predictor.card["class_temperature"]
        s, b = task.classes.index("sersic"), task.classes.index("bulge_disk")
        labels = val.labels.numpy()
        scored = (val.mag >= MAG_BINS[0]) & (val.mag <= MAG_BINS[-1])
        sersic = scored & (labels == s)
        two = scored & (val.bt >= COMPONENT_MIN_FRACTION) & (val.bt <= 1.0 - COMPONENT_MIN_FRACTION)
        card_offset = predictor.card["class_log_prior"]["sersic"]
        ratio = val.background_rms / wide
        for lo, hi in zip(NOISE_EDGES[:-1], NOISE_EDGES[1:], strict=True):
            rows = (ratio >= lo) & (ratio < hi)
            if not (sersic & rows).any() or not (two & rows).any():
                continue
            at_card = recalls(z, card_offset, sersic & rows, two & rows, s, b)
            tried = [recalls(z, o, sersic & rows, two & rows, s, b) for o in OFFSETS]
            k = int(np.argmax([min(r) for r in tried]))
            print(f"| {model_dir} | {lo:g}–{hi:g} | {np.sum(sersic & rows)} | {np.sum(two & rows)} | "
                  f"{at_card[0]:.3f} / {at_card[1]:.3f} (prior {card_offset:+.2f}) | {OFFSETS[k]:+.2f} | "
                  f"{tried[k][0]:.3f} / {tried[k][1]:.3f} |")


if __name__ == "__main__":
    main()
