#!/bin/sh
# Issue 5's figures (docs/results.md): the bulge + disk CNN beside the classical bulge + disk fit,
# and the classifier beside the fits' BIC choice, on the test sets of pipelines/train_bulge_disk.yaml.
#   sh benchmarks/evaluate_bulge_disk.sh [N_FIT_BD] [N_FIT_SERSIC]
# N_FIT_BD (default 300) bulge + disk and N_FIT_SERSIC (150) single-Sérsic test stamps get both
# classical fits (seconds each); the CNN measures all 1,000 of each set. Not run by CI.
set -e
N_BD=${1:-300}
N_S=${2:-150}
E=data/eval
mkdir -p $E
for set in bd_test sersic_test star_test; do
  galsurvey measure data/$set -o $E/$set.parquet --model sersic --no-refine --overwrite --quiet
done
galsurvey measure data/bd_test -o $E/bd_test_fit.parquet --baseline --model sersic --no-refine --first "$N_BD" --overwrite --quiet
galsurvey measure data/sersic_test -o $E/sersic_test_fit.parquet --baseline --model sersic --no-refine --first "$N_S" --overwrite --quiet
galsurvey evaluate $E/bd_test.parquet --truth data/bd_test/truth.parquet -o docs/results/bulge_disk
galsurvey evaluate $E/bd_test_fit.parquet --truth data/bd_test/truth.parquet -o docs/results/bulge_disk_vs_fit
galsurvey evaluate-classes -o docs/results/classes \
  --pair $E/bd_test.parquet data/bd_test/truth.parquet \
  --pair $E/sersic_test.parquet data/sersic_test/truth.parquet \
  --pair $E/star_test.parquet data/star_test/truth.parquet
galsurvey evaluate-classes -o docs/results/classes_vs_fit \
  --pair $E/bd_test_fit.parquet data/bd_test/truth.parquet \
  --pair $E/sersic_test_fit.parquet data/sersic_test/truth.parquet
