"""Training of a CNN (``galsurvey train``)."""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import ConfigError
from .checks import check_positive

__all__ = ["TrainingConfig"]

#: The values of ``training.psf_radii``: :data:`galsurvey.nets.conditions.PSF_RADII_METHODS` (the config layer imports
#: no network code; tests/config/test_config.py checks that the two agree).
_PSF_RADII_METHODS = ("apertures", "pixel_shells")


@dataclass(frozen=True)
class TrainingConfig:
    """Training of a CNN (``galsurvey train``; ``pipelines/train_sersic.yaml``, ``train_bulge_disk.yaml``).

    Stores are stamp-store directories made by ``galsurvey simulate stamps``; relative
    paths are taken from the directory of the YAML file. The ``bulge_disk`` task trains the
    bulge + disk regression on ``train_store`` (bulge-disk stamps) and, on those and the
    ``class_train_stores`` (stars, single Sérsic), a head that classifies each stamp as
    star, sersic or bulge_disk.
    """

    task: str = "sersic"
    """``sersic`` (single-Sérsic parameters), ``bulge_disk`` (bulge + disk parameters and the class head) or
    ``survey`` (the one-pass model of all three, told each stamp's noise and PSF, trained on cutout sets)."""
    train_store: str = "data/train"
    """Training stamp store (24,000 stamps in the paper's split)."""
    val_store: str = "data/val"
    """Validation stamp store (6,000)."""
    n_train: int = 0
    """Use only the first n_train training stamps (0 = all)."""
    n_val: int = 0
    """Use only the first n_val validation stamps (0 = all)."""
    class_train_stores: tuple[str, ...] = ()
    """Further training stores for the class head only (``bulge_disk`` task): star and sersic stamps."""
    class_val_stores: tuple[str, ...] = ()
    """Their validation stores."""
    n_class_train: int = 0
    """Use only the first n_class_train stamps of each class store (0 = all)."""
    n_class_val: int = 0
    """Use only the first n_class_val stamps of each class validation store (0 = all)."""
    simulate_train: int = 0
    """``survey`` task: cutouts to simulate into ``train_store`` if it does not exist (0: it must exist), with
    the file's instrument, noise, priors and conditions sections (``galsurvey simulate cutouts``)."""
    simulate_val: int = 0
    """Likewise for ``val_store``."""
    simulate_seed: int = 0
    """Seed of the simulated training set; the validation set takes ``simulate_seed + 1``."""
    class_loss_weight: float = 1.0
    """Weight of the class head's cross-entropy beside the regression's Gaussian NLL."""
    class_bt_range: tuple[float, float] = (0.0, 1.0)
    """``survey`` task: the bulge + disks whose B/T lies in this range train the class head as ``bulge_disk``;
    the others, whose bulge or disk carries too little of the light for two components to be told from
    one, train only the bulge + disk regression (their class is left unlabelled). Default: all of them."""
    freeze_batchnorm: bool = False
    """Hold the BatchNorm layers in evaluation mode, their statistics recomputed over the training set before
    the first epoch: the network is trained as it is evaluated (a last fine-tune, with ``init_from``). Trained
    with batch statistics, a network's evaluated outputs depend on the running statistics of the last batches
    of its training; held, they do not."""
    architecture: str = "galnet"
    """``galnet`` (default) or ``paper`` (Tuccillo et al. 2017)."""
    width: int = 32
    """Channel width of galnet's first stage."""
    stem_stride: int = 4
    """Downsampling of galnet's stem convolution (2 or 4)."""
    optimizer: str = "adamw"
    """``adamw`` or ``sgd`` (with Nesterov momentum 0.9; the paper's choice)."""
    learning_rate: float = 2e-3
    """Peak learning rate of the one-cycle schedule."""
    weight_decay: float = 1e-4
    """Decoupled weight decay."""
    epochs: int = 30
    """Passes over the training set."""
    batch_size: int = 128
    """Stamps per optimizer step."""
    augment: bool = True
    """Random flips and transposes (with the PA transformed to match)."""
    bf16: str = "auto"
    """``auto`` (bf16 autocast where the CPU has AMX/AVX512-BF16), ``on`` or ``off``."""
    threads: int = 0
    """Torch threads (0 = all cores)."""
    seed: int = 0
    """Seed of initialization, shuffling and augmentation."""
    init_from: str = ""
    """A model directory (``model.pt`` + ``model_card.json``) of the same task and architecture whose weights
    start the training instead of a random initialization (fine-tuning, e.g. on a further cutout set);
    relative to the YAML file. The card records it as ``training_config.init_from`` and its ``sha256``."""
    psf_radii: str = ""
    """How a conditioned network's condition vectors measure the PSF's r50 and r90 (``apertures`` or
    ``pixel_shells``, :mod:`galsurvey.nets.conditions`; recorded in the card). Empty: ``init_from``'s (a
    fine-tune goes on with the inputs its network learned; ``pixel_shells`` for the cards before 2026-12-24),
    else ``apertures``."""

    def __post_init__(self):
        if self.task not in ("sersic", "bulge_disk", "survey"):
            raise ConfigError("training.task", self.task, "expected sersic, bulge_disk or survey")
        if (self.task == "survey") != (self.architecture == "conditioned_galnet"):
            raise ConfigError("training.architecture", self.architecture,
                              "the survey task trains the conditioned_galnet architecture, and only it")
        if self.task == "sersic" and (self.class_train_stores or self.class_val_stores):
            raise ConfigError("training.class_train_stores", self.class_train_stores,
                              "only the bulge_disk task has a class head; remove them or set task: bulge_disk")
        if bool(self.class_train_stores) != bool(self.class_val_stores):
            raise ConfigError("training.class_val_stores", self.class_val_stores,
                              "give validation stores for the class head as well as training stores")
        if self.architecture not in ("galnet", "paper", "conditioned_galnet"):
            raise ConfigError("training.architecture", self.architecture,
                              "expected galnet, paper or conditioned_galnet")
        if self.optimizer not in ("adamw", "sgd"):
            raise ConfigError("training.optimizer", self.optimizer, "expected adamw or sgd")
        if self.bf16 not in ("auto", "on", "off"):
            raise ConfigError("training.bf16", self.bf16, "expected auto, on or off")
        if self.stem_stride not in (2, 4):
            raise ConfigError("training.stem_stride", self.stem_stride, "expected 2 or 4")
        for name in ("epochs", "batch_size", "width"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ConfigError(f"training.{name}", value, "expected a positive integer")
        if (self.simulate_train or self.simulate_val) and self.task != "survey":
            raise ConfigError("training.simulate_train", self.simulate_train,
                              "only the survey task simulates its training sets; set task: survey or make the "
                              "stores with galsurvey simulate stamps")
        for name in ("n_train", "n_val", "n_class_train", "n_class_val", "threads", "seed", "simulate_train",
                     "simulate_val", "simulate_seed"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 0):
                raise ConfigError(f"training.{name}", value, "expected a non-negative integer")
        check_positive("training.learning_rate", self.learning_rate)
        check_positive("training.class_loss_weight", self.class_loss_weight)
        bt = self.class_bt_range
        if not (isinstance(bt, tuple) and len(bt) == 2 and all(isinstance(v, int | float) for v in bt)
                and 0 <= bt[0] < bt[1] <= 1):
            raise ConfigError("training.class_bt_range", bt, "expected [lo, hi] with 0 <= lo < hi <= 1")
        if self.task != "survey" and bt != (0.0, 1.0):
            raise ConfigError("training.class_bt_range", bt,
                              "only the survey task trains on bulge + disks of known B/T in cutout sets; remove it")
        if not (isinstance(self.weight_decay, int | float) and 0 <= self.weight_decay < 1):
            raise ConfigError("training.weight_decay", self.weight_decay, "expected 0 <= weight_decay < 1")
        if not isinstance(self.init_from, str):
            raise ConfigError("training.init_from", self.init_from, "expected a path to a model directory")
        if self.psf_radii not in ("", *_PSF_RADII_METHODS):
            raise ConfigError("training.psf_radii", self.psf_radii,
                              f"expected one of {', '.join(_PSF_RADII_METHODS)} (or leave it out)")
        for name in ("train_store", "val_store"):
            if not isinstance(getattr(self, name), str):
                raise ConfigError(f"training.{name}", getattr(self, name), "expected a path to a stamp store")
        for name in ("class_train_stores", "class_val_stores"):
            if not all(isinstance(v, str) for v in getattr(self, name)):
                raise ConfigError(f"training.{name}", getattr(self, name), "expected a list of stamp-store paths")


