# The noise of the independent test fields (benchmarks/independent_fields.py: [1/4, 1/2, 1/4]-smoothed white
# noise), as galsurvey noise-correlation measures it on one of them, at the depth whose per-pixel rms is the
# CANDELS-Wide one (0.00464 e-/s): the shipped model's per-pixel noise range, correlated otherwise
# (docs/results.md, "Training on a survey's own noise correlation"). From the repository root:
#   python benchmarks/independent_fields.py make data/indep4k --size 4096
#   galsurvey noise-correlation data/indep4k/field_moffat/mosaic.fits -o data/indep_corr.fits
#   galsurvey simulate cutouts data/cut_indep_train --n 12000 --seed 901 --config pipelines/independent_noise.yaml
#   galsurvey simulate cutouts data/cut_indep_val --n 3000 --seed 902 --config pipelines/independent_noise.yaml
#   galsurvey train pipelines/train_survey_independent_noise.yaml -o models/survey-indep-noise
# (correlation_file is read from the working directory, as instrument.psf_file is.)
noise:
  correlation_file: data/indep_corr.fits
  depth_5sigma_ab: 26.772
