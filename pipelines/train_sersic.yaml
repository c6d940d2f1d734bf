# Training of the shipped single-Sérsic CNN (galsurvey/nets/weights/sersic).
# Make the data (paper split: 24,000 / 6,000 / 1,000) and train, from the repository root:
#   galsurvey simulate stamps data/train --n 24000 --seed 101
#   galsurvey simulate stamps data/val   --n 6000  --seed 102
#   galsurvey simulate stamps data/test  --n 1000  --seed 103
#   galsurvey train pipelines/train_sersic.yaml -o galsurvey/nets/weights/sersic
# Store paths are relative to this file's directory (pipelines/).
training:
  train_store: ../data/train
  val_store: ../data/val
  architecture: galnet
  width: 32
  stem_stride: 4
  optimizer: adamw
  learning_rate: 0.002
  weight_decay: 0.0001
  epochs: 35
  batch_size: 128
  augment: true
  bf16: auto
  threads: 0
  seed: 0
