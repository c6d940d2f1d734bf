# galsurvey pipeline: HST WFC3/IR F160W in CANDELS-Wide mosaics (the built-in defaults).
# Every field is documented in galsurvey/config/, docs/simulation.md and docs/pipeline.md; units are in the names.
# Regenerate with: galsurvey config > pipelines/candels_f160w.yaml
instrument:
  name: HST WFC3/IR F160W, CANDELS mosaic
  pixel_scale_arcsec: 0.06
  zero_point: 25.9463
  wavelength_nm: 1545.0
  diameter_m: 2.4
  obscuration: 0.33
  n_struts: 4
  strut_thickness: 0.05
  strut_angle_deg: 45.0
  broadening_fwhm_arcsec: 0.1252
  psf_size_px: 41
  psf_file: null
  psf_model: optical
  moffat_fwhm_arcsec: 0.18
  moffat_beta: 3.5
noise:
  depth_5sigma_ab: 27.0
  depth_aperture_radius_arcsec: 0.2
  exposure_time_s: 2100.0
  correlated: true
  correlation_radius_px: 3
sersic:
  mag_range: [18.0, 23.0]
  re_range_arcsec: [0.03, 1.9]
  q_range: [0.2, 0.8]
  n_range: [0.3, 6.2]
  n_grid_size: 99
  pa_range_deg: [0.0, 180.0]
  center_jitter_px: 0.5
bulge_disk:
  total_mag_range: [18.0, 23.0]
  bt_range: [0.0, 1.0]
  bulge_n_range: [2.0, 6.2]
  bulge_n_grid_size: 43
  disk_n: 1.0
  disk_re_range_arcsec: [0.15, 1.9]
  bulge_to_disk_re_range: [0.1, 1.0]
  disk_q_range: [0.2, 0.8]
  bulge_q_range: [0.5, 0.95]
  bulge_pa_scatter_deg: 5.0
  center_jitter_px: 0.5
star:
  mag_range: [18.0, 23.0]
  center_jitter_px: 0.5
mosaic:
  galaxy_density_per_arcmin2: 12.0
  faint_density_per_arcmin2: 60.0
  faint_mag_range: [23.0, 26.5]
  faint_re_range_arcsec: [0.03, 0.6]
  star_density_per_arcmin2: 0.5
  star_mag_range: [18.0, 25.0]
  bulge_disk_fraction: 0.0
  ra_center_deg: 53.1625
  dec_center_deg: -27.7914
  block_size_px: 2048
  max_render_radius_px: 256
conditions:
  noise_factor_range: [0.4, 3.0]
  psf_fwhm_range_arcsec: [0.15, 0.24]
  moffat_fraction: 0.25
  moffat_beta_range: [2.5, 5.0]
  field_size_px: 1024
  galaxy_density_per_arcmin2: 40.0
  bulge_disk_fraction: 0.4
  faint_density_per_arcmin2: 20.0
  star_density_per_arcmin2: 6.0
  bright_mag: 17.0
  limit_below_depth_mag: 1.5
detection:
  background_box_px: 128
  background_filter_size: 3
  kernel_fwhm_px: 3.0
  threshold_smoothed_sigma: 3.66
  smoothed_noise_ratio: null  # measured on each mosaic
  min_pixels: 10
  deblend: true
  deblend_levels: 32
  deblend_contrast: 0.005
  deblend_max_area_px: 40000
  deblend_min_area_px: 40
run:
  tile_size_px: 2048
  halo_px: 256
  max_sources_per_tile: 16384
  baseline: none
  baseline_fraction: 0.05
  baseline_seed: 0
  fit_time_limit_s: 60.0
  batch_size: 256
  cutout_chunk: 16
  refine: true
  refine_prior: true
  refine_bulge_disk: classified
  refine_neighbour_margin_px: 8.0
  hats: true
cluster:
  jobs: 2
  cores: 1
  processes: 1
  memory: 3GB
  walltime: 01:00:00
  queue: null
  account: null
  job_extra_directives: []
  job_script_prologue: []
  local_directory: null
  scheduler_host: null
