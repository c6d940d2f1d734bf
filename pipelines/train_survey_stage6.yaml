# Sixth stage of the shipped one-pass model set (docs/results.md, "The sixth and seventh stages"; tried and
# not shipped on its own on 2026-12-18): the fifth stage (pipelines/train_survey_stage5.yaml, in
# models/survey-stage5) trained for 10 epochs, one-cycle to 0.0003, on a fifth independent cutout set, with
# the BatchNorm statistics recomputed over that set and held throughout (freeze_batchnorm).
# From the repository root:
#   galsurvey simulate cutouts data/cut_train5 --n 24000 --seed 506
#   galsurvey train pipelines/train_survey_stage6.yaml -o models/survey-stage6
# Store and model paths are relative to pipelines/.
training:
  task: survey
  train_store: ../data/cut_train5
  val_store: ../data/cut_val
  init_from: ../models/survey-stage5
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
  seed: 5
