# galsurvey run on a SLURM cluster: the CANDELS-Wide defaults plus a cluster: section.
#   galsurvey run mosaic.fits --weight mosaic_wht.fits --config pipelines/cluster_slurm.yaml --cluster slurm
#   galsurvey run mosaic.fits --config pipelines/cluster_slurm.yaml --cluster slurm --dry-run   # the job script
# Sections left out take their defaults (galsurvey config --config pipelines/cluster_slurm.yaml prints them all).
# The output directory must be on a file system the compute nodes share with the submitting host.
run:
  tile_size_px: 2048
  baseline: sample
  baseline_fraction: 0.05
cluster:
  jobs: 8                 # batch jobs; each runs `processes` Dask workers
  cores: 4
  processes: 4            # one single-threaded worker per core
  memory: 12GB            # per job: about 3 GB per worker
  walltime: "04:00:00"
  queue: null             # partition; null = the cluster's default
  account: null
  job_extra_directives: []
  job_script_prologue:
    - source $HOME/venvs/galsurvey/bin/activate
  local_directory: null   # e.g. $TMPDIR for the workers' spill files
  scheduler_host: null    # an address the compute nodes can reach; null = this host's
