# Fourth stage of the shipped one-pass model set (galsurvey/nets/weights/survey; the fifth starts from it):
# the third stage (pipelines/train_survey_stage3.yaml, written to models/survey-stage3) continued for 10
# epochs, one-cycle to 0.0005, on a fourth independent cutout set (96,000 different cutouts seen in all),
# with the class head trained only on the bulge + disks whose bulge and disk each carry at least 20% of
# the light (class_bt_range; the others, a faint bulge on a disk or a faint disk under a bulge, look like
# one Sérsic and train only the bulge + disk regression). The card's class_log_prior is calibrated on the
# validation set.
# From the repository root, after the first three stages:
#   galsurvey simulate cutouts data/cut_train4 --n 24000 --seed 505
#   galsurvey train pipelines/train_survey_stage4.yaml -o models/survey-stage4
# Store and model paths are relative to pipelines/.
training:
  task: survey
  train_store: ../data/cut_train4
  val_store: ../data/cut_val
  init_from: ../models/survey-stage3
  class_bt_range: [0.2, 0.8]
  architecture: conditioned_galnet
  width: 32
  stem_stride: 4
  optimizer: adamw
  learning_rate: 0.0005
  weight_decay: 0.0001
  epochs: 10
  batch_size: 128
  augment: true
  bf16: auto
  threads: 0
  seed: 3
