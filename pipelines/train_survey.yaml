# First stage of the shipped one-pass model set (galsurvey/nets/weights/survey; then
# pipelines/train_survey_finetune.yaml and pipelines/train_survey_stage3.yaml): one conditioned network
# with single-Sérsic, bulge + disk and class heads, told each stamp's noise and PSF, trained on
# pipeline cutouts of simulated fields over 0.4-3x the CANDELS-Wide noise and PSF FWHM 0.15-0.24"
# (a quarter of the fields with a Moffat PSF; the default conditions section). From the repository root:
#   galsurvey simulate cutouts data/cut_train --n 24000 --seed 501
#   galsurvey simulate cutouts data/cut_val   --n 5000  --seed 502
#   galsurvey train pipelines/train_survey.yaml -o models/survey-stage1
# (or set simulate_train / simulate_val below and let train make them). Store paths are relative to pipelines/.
training:
  task: survey
  train_store: ../data/cut_train
  val_store: ../data/cut_val
  architecture: conditioned_galnet
  width: 32
  stem_stride: 4
  optimizer: adamw
  learning_rate: 0.002
  weight_decay: 0.0001
  epochs: 14
  batch_size: 128
  augment: true
  bf16: auto
  threads: 0
  seed: 0
