# A model set for another instrument, in one command: a ground-based survey, HSC-like i band
# (0.168"/px, Moffat seeing of FWHM 0.5-0.9", 5-sigma depth 26 at the reference noise, white noise).
# `galsurvey train` first simulates the training and validation cutout sets (simulate_train,
# simulate_val) with the sections below, then trains the one-pass model set on them:
#   galsurvey train pipelines/train_survey_ground.yaml -o models/ground
# Then measure or run with --model models/ground (and this file's instrument in the pipeline config).
# An example, not a shipped model: the priors (sizes, magnitudes) and depth should be set for your survey.
instrument:
  name: ground-based i band, HSC-like (example)
  pixel_scale_arcsec: 0.168
  zero_point: 27.0
  psf_model: moffat
  moffat_fwhm_arcsec: 0.7
  moffat_beta: 3.5
noise:
  depth_5sigma_ab: 26.0
  depth_aperture_radius_arcsec: 0.75
  exposure_time_s: 1200.0
  correlated: false
sersic:
  re_range_arcsec: [0.1, 3.0]
conditions:
  noise_factor_range: [0.5, 2.0]
  psf_fwhm_range_arcsec: [0.5, 0.9]
  moffat_fraction: 1.0
  moffat_beta_range: [2.5, 4.5]
detection:
  kernel_fwhm_px: 4.0
training:
  task: survey
  train_store: ../data/ground_train
  val_store: ../data/ground_val
  simulate_train: 20000
  simulate_val: 4000
  simulate_seed: 701
  architecture: conditioned_galnet
  width: 32
  stem_stride: 4
  epochs: 30
  batch_size: 128
