# An eighth stage of the one-pass model set, tried on 2026-12-18 and not shipped (eleventh session; no more
# precise than the seventh: docs/results.md, "The sixth and seventh stages"): the seventh stage (pipelines/train_survey_stage7.yaml, in models/survey-stage7) trained
# for 10 epochs more, one-cycle to 0.0003, on a seventh independent cutout set, with the BatchNorm statistics
# recomputed over that set and held throughout (freeze_batchnorm): the sixth stage's recipe on new data.
# From the repository root:
#   galsurvey simulate cutouts data/cut_train7 --n 24000 --seed 508
#   galsurvey train pipelines/train_survey_stage8.yaml -o models/survey-stage8
# Store and model paths are relative to pipelines/.
training:
  task: survey
  train_store: ../data/cut_train7
  val_store: ../data/cut_val
  init_from: ../models/survey-stage7
  class_bt_range: [0.2, 0.8]
  freeze_batchnorm: true
  architecture: conditioned_galnet
  width: 32
  stem_stride: 4
  optimizer: adamw
  learning_rate: 0.0003
  weight_decay: 0.0001
  epochs: 10
  batch_size: 128
  augment: true
  bf16: auto
  threads: 0
  seed: 7
