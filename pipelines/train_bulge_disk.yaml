# Training of the shipped bulge + disk CNN with its star / sersic / bulge_disk class head
# (galsurvey/nets/weights/bulge_disk). Make the data and train, from the repository root:
#   galsurvey simulate stamps data/bd_train     --model bulge-disk --n 24000 --seed 201
#   galsurvey simulate stamps data/bd_val       --model bulge-disk --n 6000  --seed 202
#   galsurvey simulate stamps data/bd_test      --model bulge-disk --n 1000  --seed 203
#   galsurvey simulate stamps data/star_train   --model star       --n 6000  --seed 401
#   galsurvey simulate stamps data/star_val     --model star       --n 2000  --seed 402
#   galsurvey simulate stamps data/star_test    --model star       --n 1000  --seed 403
#   galsurvey simulate stamps data/sersic_train --model sersic     --n 6000  --seed 301
#   galsurvey simulate stamps data/sersic_val   --model sersic     --n 2000  --seed 302
#   galsurvey simulate stamps data/sersic_test  --model sersic     --n 1000  --seed 103  (= data/test)
#   galsurvey train pipelines/train_bulge_disk.yaml -o galsurvey/nets/weights/bulge_disk
# The regression learns from the bulge-disk stamps only; the class head from all of them,
# with the classes weighted to count equally. Store paths are relative to pipelines/.
training:
  task: bulge_disk
  train_store: ../data/bd_train
  val_store: ../data/bd_val
  class_train_stores: [../data/star_train, ../data/sersic_train]
  class_val_stores: [../data/star_val, ../data/sersic_val]
  class_loss_weight: 1.0
  architecture: galnet
  width: 32
  stem_stride: 4
  optimizer: adamw
  learning_rate: 0.002
  weight_decay: 0.0001
  epochs: 30
  batch_size: 128
  augment: true
  bf16: auto
  threads: 0
  seed: 0
