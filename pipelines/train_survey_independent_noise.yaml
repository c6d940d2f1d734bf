# The shipped one-pass survey model (galsurvey/nets/weights/survey) fine-tuned for 6 epochs, one-cycle to
# 0.0003 with BatchNorm held, on 12,000 cutouts whose noise is correlated as the independent test fields'
# (pipelines/independent_noise.yaml says how the sets are made); the card's error scales calibrated on the
# 3,000 validation cutouts. An experiment, not shipped (docs/results.md, "Training on a survey's own noise
# correlation"). Store and model paths are relative to pipelines/.
training:
  task: survey
  train_store: ../data/cut_indep_train
  val_store: ../data/cut_indep_val
  init_from: ../galsurvey/nets/weights/survey
  class_bt_range: [0.2, 0.8]
  freeze_batchnorm: true
  architecture: conditioned_galnet
  width: 32
  stem_stride: 4
  optimizer: adamw
  learning_rate: 0.0003
  weight_decay: 0.0001
  epochs: 6
  batch_size: 128
  augment: true
  bf16: auto
  threads: 0
  seed: 9
