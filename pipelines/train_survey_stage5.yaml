# Fifth stage of the shipped one-pass model set (shipped from 2026-12-18 until the seventh stage): the fourth stage
# (pipelines/train_survey_stage4.yaml, written to models/survey-stage4) trained for 3 more epochs, one-cycle
# to 0.0001, on the fourth cutout set with its BatchNorm statistics recomputed over that set and held
# (freeze_batchnorm): trained with batch statistics, the network's evaluated magnitudes moved by several
# 0.01 mag with the running statistics of the last batches of each epoch (docs/results.md, "The fourth and
# fifth stages"). The card's class_log_prior is calibrated on the validation set.
# From the repository root, after the first four stages:
#   galsurvey train pipelines/train_survey_stage5.yaml -o models/survey-stage5
# (while it was shipped it was written to galsurvey/nets/weights/survey; the sixth stage starts from
# models/survey-stage5)
# Store and model paths are relative to pipelines/.
training:
  task: survey
  train_store: ../data/cut_train4
  val_store: ../data/cut_val
  init_from: ../models/survey-stage4
  class_bt_range: [0.2, 0.8]
  freeze_batchnorm: true
  architecture: conditioned_galnet
  width: 32
  stem_stride: 4
  optimizer: adamw
  learning_rate: 0.0001
  weight_decay: 0.0001
  epochs: 3
  batch_size: 128
  augment: true
  bf16: auto
  threads: 0
  seed: 4
