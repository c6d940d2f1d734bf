"""Reading and writing: FITS images and PSFs, the Zarr stamp store, Parquet tables."""
