# Second stage of the shipped one-pass model set (galsurvey/nets/weights/survey, whose third stage is
# pipelines/train_survey_stage3.yaml): the first stage (pipelines/train_survey.yaml, 14 epochs on
# data/cut_train) continued for 10 epochs on a further, independent cutout set, so that the network has
# seen 48,000 different cutouts. From the repository root:
#   galsurvey simulate cutouts data/cut_train  --n 24000 --seed 501
#   galsurvey simulate cutouts data/cut_val    --n 5000  --seed 502
#   galsurvey train pipelines/train_survey.yaml -o models/survey-stage1
#   galsurvey simulate cutouts data/cut_train2 --n 24000 --seed 503
#   galsurvey train pipelines/train_survey_finetune.yaml -o models/survey-stage2
# Store and model paths are relative to pipelines/.
training:
  task: survey
  train_store: ../data/cut_train2
  val_store: ../data/cut_val
  init_from: ../models/survey-stage1
  architecture: conditioned_galnet
  width: 32
  stem_stride: 4
  optimizer: adamw
  learning_rate: 0.001
  weight_decay: 0.0001
  epochs: 10
  batch_size: 128
  augment: true
  bf16: auto
  threads: 0
  seed: 1
