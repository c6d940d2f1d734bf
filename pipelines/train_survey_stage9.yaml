# A ninth stage of the one-pass model set (2026-12-24; docs/results.md, "The PSF's radii measured on exact
# apertures"): the shipped seventh stage (galsurvey/nets/weights/survey) trained for 4 epochs more on an
# independent cutout set with the PSF's r50 and r90 in its condition vectors measured on exact circular
# apertures (nets.conditions.PSF_RADII "apertures") instead of on whole pixels, which had made them steps
# (r50 one of sqrt(2), 2, sqrt(5) px for 261 of 300 PSFs): the seventh stage's recipe (one-cycle to 0.0003,
# BatchNorm statistics recomputed over the set and held) on new data.
# From the repository root:
#   galsurvey simulate cutouts data/cut_train9 --n 24000 --seed 509
#   galsurvey simulate cutouts data/cut_val --n 5000 --seed 502
#   galsurvey train pipelines/train_survey_stage9.yaml -o models/survey-stage9
# Store and model paths are relative to pipelines/.
training:
  task: survey
  train_store: ../data/cut_train9
  val_store: ../data/cut_val
  init_from: ../galsurvey/nets/weights/survey
  class_bt_range: [0.2, 0.8]
  freeze_batchnorm: true
  architecture: conditioned_galnet
  width: 32
  stem_stride: 4
  optimizer: adamw
  learning_rate: 0.0003
  weight_decay: 0.0001
  epochs: 4
  batch_size: 128
  augment: true
  bf16: auto
  threads: 0
  seed: 9
  psf_radii: apertures  # not init_from's pixel_shells: the experiment
