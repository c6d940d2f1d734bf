# The paper's architecture (Tuccillo et al. 2017: six convolutions, three max-pools, two dropouts,
# two fully connected layers, SGD) on the same data as the shipped model, for comparison only.
#   galsurvey train pipelines/train_sersic_paper.yaml -o models/sersic-paper
# It is ~10x slower per epoch than galnet on this CPU, so it gets fewer epochs (see docs/results.md).
training:
  train_store: ../data/train
  val_store: ../data/val
  architecture: paper
  optimizer: sgd
  learning_rate: 0.01
  weight_decay: 0.0001
  epochs: 2
  batch_size: 128
  augment: true
  bf16: auto
  threads: 0
  seed: 0
