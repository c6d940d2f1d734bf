# Third stage of the shipped one-pass model set (the fourth, train_survey_stage4.yaml, starts from it; this
# stage was shipped until 2026-12-18): the second stage (pipelines/train_survey_finetune.yaml, written to
# models/survey-stage2) continued for 10 epochs, one-cycle to 0.0007, on a third independent cutout set, so
# that the network has seen 72,000 different cutouts.
# From the repository root, after the first two stages:
#   galsurvey simulate cutouts data/cut_train3 --n 24000 --seed 504
#   galsurvey train pipelines/train_survey_stage3.yaml -o models/survey-stage3
# Store and model paths are relative to pipelines/.
training:
  task: survey
  train_store: ../data/cut_train3
  val_store: ../data/cut_val
  init_from: ../models/survey-stage2
  architecture: conditioned_galnet
  width: 32
  stem_stride: 4
  optimizer: adamw
  learning_rate: 0.0007
  weight_decay: 0.0001
  epochs: 10
  batch_size: 128
  augment: true
  bf16: auto
  threads: 0
  seed: 2
