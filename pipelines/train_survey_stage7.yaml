# Seventh and last stage of the shipped one-pass model set (galsurvey/nets/weights/survey, since 2026-12-18,
# eleventh session; docs/results.md, "The sixth and seventh stages"): the sixth stage
# (pipelines/train_survey_stage6.yaml, in models/survey-stage6) trained for 10 epochs more, one-cycle to
# 0.0003, on a sixth independent cutout set, with the BatchNorm statistics recomputed over that set and held
# throughout (freeze_batchnorm): the sixth stage's recipe on new data. The card's class_log_prior is
# calibrated on the validation set.
# From the repository root:
#   galsurvey simulate cutouts data/cut_train6 --n 24000 --seed 507
#   galsurvey train pipelines/train_survey_stage7.yaml -o models/survey-stage7
#   cp models/survey-stage7/model.pt models/survey-stage7/model_card.json galsurvey/nets/weights/survey/
# (the eighth stage, pipelines/train_survey_stage8.yaml, starts from models/survey-stage7)
# Store and model paths are relative to pipelines/.
training:
  task: survey
  train_store: ../data/cut_train6
  val_store: ../data/cut_val
  init_from: ../models/survey-stage6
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
  seed: 6
