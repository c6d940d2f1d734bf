"""The ``galsurvey`` command: parse, call one library function, report.

Nothing scientific lives here. A :class:`~galsurvey.errors.GalSurveyError` or a usage error
becomes one line on stderr and exit status 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import dataclasses
import re
import sys
from pathlib import Path

import click

from . import __version__
from .config import BULGE_DISK_CHOICES, DEPTH_PRESETS, NEIGHBOUR_MARGIN_PX, PipelineConfig, dump_config, load_config
from .errors import GalSurveyError

__all__ = ["cli", "main", "run_main"]

#: The command-line spelling of the library arguments that error messages name (GalSurveyError.arguments).
_OPTION_OF_ARGUMENT = {
    "bd_model_dir": "--bd-model", "bulge_disk_dir": "--bd-model", "cluster": "--cluster", "fit_init": "--fit-init",
    "fit_time_limit_s": "--fit-time-limit", "first": "--first", "force_domain": "--force-domain", "hdu": "--hdu",
    "model": "--model",
    "model_dir": "--model", "sersic_dir": "--model", "n": "--n", "noise_map": "--noise-map", "nx": "--size NX",
    "ny": "--size NY", "out_dir": "-o", "outdir": "--outdir", "overwrite": "--overwrite",
    "pixel_scale_arcsec": "--pixel-scale", "psf": "--psf", "psf_path": "--psf", "radius": "--radius",
    "resume": "--resume",
    "rms": "--rms", "background_rms": "--background-rms",
    "scheduler": "--scheduler", "seed": "--seed", "weight": "--weight", "zero_point": "--zero-point",
}

_CONFIG = click.option("--config", "--pipeline", "config_path", type=click.Path(dir_okay=False, path_type=Path),
                       help="Pipeline YAML (default: built-in CANDELS-Wide F160W, as pipelines/candels_f160w.yaml).")
_DEPTH = click.option("--depth", type=click.Choice(sorted(DEPTH_PRESETS)),
                      help="CANDELS depth preset for the noise (overrides the config's noise depth).")
_WORKERS = click.option("--workers", type=click.IntRange(min=1), default=None,
                        help="Processes to use (default: all cores).")
_OVERWRITE = click.option("--overwrite", is_flag=True,
                          help="Replace existing outputs (once the new ones are complete).")
_QUIET = click.option("--quiet", is_flag=True, help="No progress (bar on a terminal, lines in a log).")
_MODEL = click.option("--model", "model_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
                      help="Model directory or shipped model name (default: 'survey', the one-pass model "
                           "trained across depths and PSFs; 'sersic': the two-model set of CANDELS-Wide only).")
_BD_MODEL = click.option("--bd-model", "bd_model_dir", type=click.Path(file_okay=False, path_type=Path),
                         default=None, help="With a single-Sérsic --model: the bulge + disk model with the class head.")
_FORCE_DOMAIN = click.option("--force-domain", is_flag=True,
                             help="Measure data whose PSF or noise lies far outside what the models were trained on "
                                  "(refused otherwise); every object is flagged.")


def _resolve_config(config_path: Path | None, depth: str | None) -> PipelineConfig:
    config = load_config(config_path)
    if depth is not None:
        config = config.replace(noise=dataclasses.replace(config.noise, **DEPTH_PRESETS[depth]))
    return config


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="galsurvey")
def cli():
    """galsurvey: galaxy morphology for surveys, from simulated or real mosaics to catalogs."""


@cli.group()
def simulate():
    """Simulate HST/CANDELS-like stamps and mosaics with known truth."""


@simulate.command("stamps")
@click.argument("out", type=click.Path(path_type=Path))
@click.option("--n", "n", type=int, required=True, help="Number of 128x128 stamps.")
@click.option("--seed", type=int, required=True, help="Seed; the same seed gives the same stamps.")
@click.option("--model", type=click.Choice(["sersic", "bulge-disk", "star"]), default="sersic", show_default=True,
              help="One Sérsic component, bulge + disk, or a star (the PSF).")
@click.option("--chunk", type=int, default=64, show_default=True, help="Stamps per Zarr chunk and per task.")
@_CONFIG
@_DEPTH
@_WORKERS
@_OVERWRITE
@_QUIET
def simulate_stamps_cmd(out, n, seed, model, chunk, config_path, depth, workers, overwrite, quiet):
    """Simulate N stamps into the stamp-store directory OUT (stamps.zarr + truth.parquet)."""
    from .sim.stamps import simulate_stamps

    config = _resolve_config(config_path, depth)
    result = simulate_stamps(out, n, seed, model=model, config=config, workers=workers, chunk=chunk,
                             overwrite=overwrite, progress=not quiet)
    click.echo(f"wrote {result.n_stamps} {model} stamps to {result.path} "
               f"(background rms {result.background_rms:.5f} e-/s per pixel)")


@simulate.command("cutouts")
@click.argument("out", type=click.Path(path_type=Path))
@click.option("--n", "n", type=int, required=True, help="Number of cutouts.")
@click.option("--seed", type=int, required=True, help="Seed; the same seed and config give the same set.")
@_CONFIG
@_WORKERS
@_OVERWRITE
@_QUIET
def simulate_cutouts_cmd(out, n, seed, config_path, workers, overwrite, quiet):
    """Simulate N pipeline cutouts into the stamp-store directory OUT: simulated fields over the config's
    range of noise levels and PSFs (its conditions section), cut out by the pipeline's own detection."""
    from .sim.cutouts import simulate_cutouts

    path = simulate_cutouts(out, n, seed, config=_resolve_config(config_path, None), workers=workers,
                            overwrite=overwrite, progress=not quiet)
    click.echo(f"wrote {n} cutouts to {path}")


@simulate.command("mosaic")
@click.argument("out", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--size", nargs=2, type=int, required=True, metavar="NX NY", help="Mosaic size in pixels.")
@click.option("--seed", type=int, required=True, help="Seed; the same seed gives the same mosaic.")
@click.option("--noise-map", type=click.Choice(["rms", "weight"]), default=None,
              help="Also write an rms map (<stem>_rms.fits) or a weight map (<stem>_wht.fits).")
@_CONFIG
@_DEPTH
@_WORKERS
@_OVERWRITE
@_QUIET
def simulate_mosaic_cmd(out, size, seed, noise_map, config_path, depth, workers, overwrite, quiet):
    """Simulate a CANDELS-like mosaic OUT.fits and its truth catalog <stem>_truth.parquet."""
    from .sim.mosaic import simulate_mosaic

    config = _resolve_config(config_path, depth)
    result = simulate_mosaic(out, size[0], size[1], seed, config=config, noise_map=noise_map, workers=workers,
                             overwrite=overwrite, progress=not quiet)
    click.echo(f"wrote {result.nx}x{result.ny} mosaic {result.path} with {result.n_objects} objects; "
               f"truth in {result.truth_path}"
               + (f"; noise map {result.noise_map_path}" if result.noise_map_path else ""))


@cli.command("config")
@_CONFIG
@_DEPTH
def config_cmd(config_path, depth):
    """Print the resolved configuration as YAML (the defaults, or a pipeline file's)."""
    click.echo(dump_config(_resolve_config(config_path, depth)), nl=False)


@cli.command("train")
@click.argument("config_path", metavar="CONFIG.yaml", type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Directory for checkpoints and the final model.pt + model_card.json.")
@click.option("--resume", is_flag=True, help="Continue from OUT/checkpoint.pt.")
@click.option("--epochs", type=int, default=None, help="Override the config's number of epochs.")
@click.option("--n-train", type=int, default=None, help="Override: use only the first N training stamps.")
@click.option("--epochs-this-run", type=int, default=None,
              help="Stop after this many epochs (continue later with --resume), e.g. within a job's wall time.")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Processes that simulate the file's training sets, if it asks for any (default: all cores; "
                   "the training's torch threads are the file's training.threads).")
@_QUIET
def train_cmd(config_path, out_dir, resume, epochs, n_train, epochs_this_run, workers, quiet):
    """Train the CNN described by CONFIG.yaml (pipelines/train_survey.yaml: the shipped one-pass model set).

    A survey-task file that asks for simulated sets (simulate_train, simulate_val) first simulates them with its
    instrument, noise and conditions sections: pipelines/train_survey_ground.yaml trains for another instrument.
    """
    from .config import load_training_config, load_training_pipeline
    from .nets.train import train

    config, base = load_training_config(config_path)
    overrides = {k: v for k, v in (("epochs", epochs), ("n_train", n_train)) if v is not None}
    config = dataclasses.replace(config, **overrides)
    if config.simulate_train or config.simulate_val:
        from .sim.cutouts import simulate_training_sets

        simulate_training_sets(config, base, load_training_pipeline(config_path), workers=workers,
                               progress=not quiet)
    result = train(config, out_dir, base_dir=base, resume=resume, progress=not quiet, epochs_this_run=epochs_this_run)
    if result is None:
        click.echo(f"stopped after {epochs_this_run} epochs; continue with --resume (checkpoint in {out_dir})")
        return
    click.echo(f"trained {config.architecture} in {result.seconds:.0f} s; validation loss {result.val_loss:.3f}; "
               f"model in {result.weights}, card {result.card}")


@cli.command("measure")
@click.argument("stamps", type=click.Path(path_type=Path))
@click.option("-o", "--out", "out_path", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Output Parquet table, one row per stamp.")
@click.option("--baseline", is_flag=True,
              help="Also run the classical Sérsic and bulge + disk fits (pyimfit): the fit_* columns.")
@click.option("--fit-init", type=click.Choice(["moments", "cnn"]), default="moments", show_default=True,
              help="Starting values of the classical fits.")
@click.option("--refine/--no-refine", default=True, show_default=True,
              help="Refine each galaxy's single-Sérsic answer (and, see --refine-bd, its bulge + disk one) by a "
                   "model fit started from the CNN: the ref_* columns (--no-refine: the CNN alone, several times "
                   "faster, no ref_* columns).")
@click.option("--refine-prior/--no-refine-prior", default=True, show_default=True,
              help="Use the CNN's estimate and error as the refinement's Gaussian prior.")
@click.option("--refine-bd", "refine_bulge_disk", type=click.Choice(BULGE_DISK_CHOICES), default="classified",
              show_default=True, help="Which refined galaxies are also refined with a bulge + disk model: those the "
                                      "CNN classifies bulge_disk, all, or none.")
@click.option("--neighbour-margin", "neighbour_margin_px", type=click.FloatRange(min=0), default=None,
              help="Pixels about a pipeline cutout's masked neighbours that the refined fits also leave out "
                   f"(default {NEIGHBOUR_MARGIN_PX:g}; 0: the masks as they are).")
@click.option("--first", type=click.IntRange(min=1), default=None, help="Measure only the first N stamps.")
@click.option("--fit-time-limit", "fit_time_limit_s", type=click.FloatRange(min=0, min_open=True), default=60.0,
              show_default=True, help="Stop a classical fit after this many seconds (status timed_out).")
@click.option("--psf", "psf_path", type=click.Path(dir_okay=False, path_type=Path),
              help="PSF FITS image (default: the store's PSF, or the configured instrument's for FITS input).")
@click.option("--pixel-scale", "pixel_scale_arcsec", type=float, default=None,
              help="Pixel scale, arcsec (default: from the input).")
@click.option("--zero-point", "--zeropoint", "zero_point", type=float, default=None,
              help="AB zero point (default: from the input).")
@click.option("--background-rms", "background_rms", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Background rms per pixel of every stamp, e-/s (default: the store's, a FITS RMS/NOISE/ERR "
                   "extension's, or estimated from each stamp's source-free pixels).")
@_MODEL
@_BD_MODEL
@_CONFIG
@_FORCE_DOMAIN
@_WORKERS
@_OVERWRITE
@_QUIET
def measure_cmd(stamps, out_path, baseline, fit_init, refine, refine_prior, refine_bulge_disk, neighbour_margin_px,
                first, fit_time_limit_s, psf_path, pixel_scale_arcsec, zero_point, background_rms, model_dir,
                bd_model_dir, config_path, force_domain, workers, overwrite, quiet):
    """Measure the stamps in STAMPS (a stamp store, a run's cutouts.zarr, a FITS cube or a 2-D FITS stamp)."""
    from .measure import measure

    result = measure(stamps, out_path, baseline=baseline, psf_path=psf_path, pixel_scale_arcsec=pixel_scale_arcsec,
                     zero_point=zero_point, background_rms=background_rms, config=load_config(config_path),
                     model_dir=model_dir, bd_model_dir=bd_model_dir, fit_init=fit_init, first=first,
                     fit_time_limit_s=fit_time_limit_s,
                     force_domain=force_domain, workers=workers, overwrite=overwrite, progress=not quiet,
                     refine=refine, refine_prior=refine_prior, refine_bulge_disk=refine_bulge_disk,
                     neighbour_margin_px=neighbour_margin_px)
    line = (f"measured {result.n_stamps} stamps into {result.path}: CNN {result.cnn_seconds:.2f} s "
            f"({result.n_stamps / max(result.cnn_seconds, 1e-9):.0f} stamps/s)")
    if result.refine_seconds is not None:
        line += f", refinement {result.refine_seconds:.2f} s"
    if result.fit_seconds is not None:
        line += f", classical fit {result.fit_seconds:.1f} s ({result.fit_seconds / result.cnn_seconds:.0f}x slower)"
    click.echo(line)
    from .nets.domain import DISAGREEMENT_SIGMA

    use = "use the ref_* columns" if refine else "measure without --no-refine and use the ref_* columns"
    if result.noise_correlation.get("warning"):
        click.echo(f"warning: {result.noise_correlation['warning']}", err=True)
    for judged in result.disagreement.values():
        if judged["flagged"]:
            click.echo(f"warning: the refined fits lie beyond {DISAGREEMENT_SIGMA:g}σ of the CNN's answer for "
                       f"{judged['fraction']:.0%} of "
                       f"the {judged['galaxies']} refined galaxies (under 10% where the CNN knows the PSF): the PSF is "
                       f"unlike those the CNN was trained on, its stamps are flagged (cnn_flags 8); {use}, or train "
                       f"models for these data (galsurvey train)", err=True)


@cli.command("evaluate")
@click.argument("pred", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--truth", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Truth table of the same stamps (truth.parquet of the stamp store).")
@click.option("-o", "--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Directory for metrics.md, metrics.json and the figures.")
@click.option("--model", type=click.Choice(["sersic", "bulge-disk"]), default="sersic", show_default=True,
              help="For a cutout set (stars, single Sérsics and bulge + disks): which objects to evaluate.")
def evaluate_cmd(pred, truth, out_dir, model):
    """Bias, dispersion, outliers and coverage per magnitude bin, CNN beside the classical fit."""
    from .evaluate import evaluate

    evaluate(pred, truth, out_dir, model=model)
    click.echo(f"wrote {out_dir / 'metrics.md'}, {out_dir / 'metrics.json'} and the figures in {out_dir}")


@cli.command("evaluate-classes")
@click.option("--pair", "pairs", type=(click.Path(dir_okay=False, path_type=Path),
                                       click.Path(dir_okay=False, path_type=Path)), multiple=True, required=True,
              help="A 'measure' table and the truth table of its stamps; give one pair per stamp set.")
@click.option("-o", "--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Directory for classes.md and classes.json.")
def evaluate_classes_cmd(pairs, out_dir):
    """Confusion matrix and accuracies of the star / sersic / bulge_disk class on stamp sets of known class."""
    from .evaluate import evaluate_classes

    evaluate_classes(pairs, out_dir)
    click.echo(f"wrote {out_dir / 'classes.md'} and {out_dir / 'classes.json'}")


def _hdu(value: str | None):
    return int(value) if value is not None and value.isdigit() else value


@cli.command("noise-correlation")
@click.argument("mosaic", type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--out", "out_path", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="The FITS image of the correlation to write (for noise.correlation_file).")
@click.option("--weight", type=click.Path(dir_okay=False, path_type=Path), help="Inverse-variance weight map.")
@click.option("--rms", type=click.Path(dir_okay=False, path_type=Path), help="Background rms map.")
@click.option("--hdu", default=None, help="HDU of the image, number or name (default: the first 2-D image).")
@click.option("--radius", type=int, default=3, show_default=True, help="Largest pixel lag (1-10).")
@_CONFIG
@_OVERWRITE
def noise_correlation_cmd(mosaic, out_path, weight, rms, hdu, radius, config_path, overwrite):
    """Measure MOSAIC's pixel noise correlation on its source-free pixels, to train models on such noise
    (noise.correlation_file in the pipeline or training YAML)."""
    from .nets.cards import ModelCards
    from .noise_correlation import measure_noise_correlation

    config = _resolve_config(config_path, None)
    result = measure_noise_correlation(mosaic, out_path, weight=weight, rms=rms, hdu=_hdu(hdu), radius=radius,
                                       config=config, overwrite=overwrite)
    shipped = ModelCards.load().noise_correlation(result.smoothed_noise_ratio,
                                                  config.detection.kernel_fwhm_px)["trained"]
    click.echo(f"wrote {result.path}: pixel correlation to lag {radius} from {result.n_windows} windows; the "
               f"detection's smoothing leaves {result.smoothed_noise_ratio:.3f} of such noise's rms (the shipped "
               f"models' training noise: {shipped:.3f}); train on it with noise.correlation_file: {result.path}")


@cli.command("run")
@click.argument("mosaics", nargs=-1, required=True, type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--outdir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Output directory (default: <mosaic or survey file stem>_galsurvey beside it).")
@click.option("--weight", type=click.Path(dir_okay=False, path_type=Path), help="Inverse-variance weight map.")
@click.option("--rms", type=click.Path(dir_okay=False, path_type=Path), help="Background rms map (e-/s).")
@click.option("--psf", type=click.Path(dir_okay=False, path_type=Path),
              help="PSF FITS image at the mosaic's pixel scale (default: the pipeline's F160W model).")
@click.option("--zero-point", "--zeropoint", "zero_point", type=float, default=None,
              help="AB zero point (default: PHOTZP or MAGZERO).")
@click.option("--hdu", default=None, help="HDU of the image, number or name (default: the first 2-D image).")
@click.option("--baseline", type=click.Choice(["none", "sample", "all"]), default=None,
              help="Classical fit for no objects, a sample, or all (default: the pipeline's run.baseline).")
@_CONFIG
@click.option("--scheduler", default=None, metavar="ADDRESS", help="Use a running Dask scheduler (tcp://host:port).")
@click.option("--cluster", type=click.Choice(["slurm", "pbs"]), default=None,
              help="Start Dask workers as batch jobs (dask-jobqueue; the pipeline's cluster: section).")
@click.option("--dry-run", is_flag=True, help="With --cluster: print the job script and stop.")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Worker processes of the local cluster (default: all cores).")
@click.option("--resume", is_flag=True, help="Continue a run in OUTDIR: only unfinished tiles are processed.")
@click.option("--overwrite", is_flag=True, help="Delete the previous run in OUTDIR first (only a galsurvey run).")
@_MODEL
@_BD_MODEL
@_FORCE_DOMAIN
@_QUIET
def run_cmd(mosaics, outdir, weight, rms, psf, zero_point, hdu, baseline, config_path, scheduler, cluster, dry_run,
            workers, resume, overwrite, model_dir, bd_model_dir, force_domain, quiet):
    """Detect, measure and fit every source of a mosaic into a Parquet catalog (see docs/pipeline.md).

    MOSAICS is one FITS mosaic, several (one field each), or a survey file (YAML: per field its mosaic,
    weight or rms map, PSF, zero point, HDU), run in one graph into one catalog with the overlaps resolved.

    Exit status: 0 complete, 2 bad input, 3 incomplete (some tiles failed or fields were skipped: fix and
    rerun with --resume).
    """
    from .pipeline import EXIT_INCOMPLETE, run

    if dry_run:
        from .cluster import job_script

        if cluster is None:
            raise click.UsageError("--dry-run prints a batch job script: give --cluster slurm or --cluster pbs")
        click.echo(job_script(cluster, load_config(config_path).cluster), nl=False)
        return
    first = mosaics[0]
    survey = len(mosaics) > 1 or first.suffix in (".yaml", ".yml")
    if outdir is None:
        stem = first.name[:-5] if first.name.endswith(".fits") else first.stem
        outdir = first.with_name(f"{stem}_galsurvey")
    options = dict(baseline=baseline, config=load_config(config_path), scheduler=scheduler, cluster=cluster,
                   workers=workers, resume=resume, overwrite=overwrite, model_dir=model_dir,
                   bd_model_dir=bd_model_dir, force_domain=force_domain, progress=not quiet, echo=click.echo)
    if survey:
        _run_survey(mosaics, outdir, (weight, rms, psf, zero_point, hdu), options)
        return
    result = run(first, outdir, weight=weight, rms=rms, psf=psf, zero_point=zero_point, hdu=_hdu(hdu), **options)
    done = result.n_tiles - len(result.failed)
    click.echo(f"{result.n_objects} objects in {done}/{result.n_tiles} tiles"
               + (f" ({result.skipped} from the previous run)" if result.skipped else "")
               + f", {result.n_fitted} fitted, in {result.seconds:.1f} s "
               f"({result.n_objects / max(result.seconds, 1e-9):.0f} objects/s); catalog {result.catalog}"
               + (f"; report {result.report}" if result.report else ""))
    for tile, reason in sorted(result.failed.items()):
        click.echo(f"galsurvey: tile {tile} failed: {reason}", err=True)
    if result.failed:
        click.echo(f"galsurvey: run incomplete ({len(result.failed)} tiles failed); fix the cause and rerun with "
                   f"--resume", err=True)
        raise click.exceptions.Exit(EXIT_INCOMPLETE)


def _run_survey(mosaics, outdir, per_mosaic, options) -> None:
    """``galsurvey run`` of several mosaics or a survey file."""
    from .pipeline import EXIT_INCOMPLETE
    from .pipeline.survey import fields_of_mosaics, load_survey, run_survey

    if any(v is not None for v in per_mosaic):
        raise click.UsageError("--weight, --rms, --psf, --zero-point and --hdu belong to one mosaic; give each "
                               "field's in a survey file (docs/pipeline.md)")
    if len(mosaics) == 1:
        fields = load_survey(mosaics[0])
    elif any(m.suffix in (".yaml", ".yml") for m in mosaics):
        raise click.UsageError("give one survey file, or several mosaics, not both")
    else:
        fields = fields_of_mosaics(mosaics)
    result = run_survey(fields, outdir, **options)
    click.echo(f"{result.n_fields - len(result.skipped_fields)}/{result.n_fields} fields in {result.seconds:.1f} s"
               + (f"; {result.n_objects} objects ({result.n_duplicates} duplicates in overlaps dropped), catalog "
                  f"{result.catalog}" if result.catalog else ""))
    for name, tiles in sorted(result.failed_tiles.items()):
        for tile, reason in sorted(tiles.items()):
            click.echo(f"galsurvey: field {name} tile {tile} failed: {reason}", err=True)
    if not result.complete:
        click.echo(f"galsurvey: survey incomplete ({len(result.skipped_fields)} fields skipped, "
                   f"{sum(map(len, result.failed_tiles.values()))} tiles failed); no survey catalog yet: fix the "
                   f"cause and rerun with --resume", err=True)
        raise click.exceptions.Exit(EXIT_INCOMPLETE)


@cli.group()
def catalog():
    """Convert and inspect the catalogs of galsurvey runs."""


@catalog.command("hats")
@click.argument("outdir", type=click.Path(exists=True, file_okay=False, path_type=Path))
@_WORKERS
def catalog_hats(outdir, workers):
    """Write OUTDIR/catalog.hats, the HATS catalog of the run in OUTDIR (needs galsurvey[hats])."""
    from .io.hats import write_hats

    click.echo(f"wrote {write_hats(outdir, workers=workers or 1)}")


@cli.command("demo")
@click.option("-o", "--outdir", type=click.Path(file_okay=False, path_type=Path), default=Path("galsurvey-demo"),
              show_default=True, help="Directory for the demo's outputs (a previous demo there is replaced).")
@click.option("--size", type=click.IntRange(min=256), default=1024, show_default=True,
              help="Side of the demo mosaic, pixels.")
@_WORKERS
@_QUIET
def demo_cmd(outdir, size, workers, quiet):
    """Simulate a small CANDELS-like mosaic, run the whole pipeline on it and compare with the truth."""
    from .demo import demo

    result = demo(outdir, size=size, workers=workers, progress=not quiet, echo=click.echo)
    run, acc = result.run, result.accuracy
    click.echo(f"catalog: {run.catalog} ({run.n_objects} objects, {run.n_fitted} with the classical fit; "
               f"{run.seconds:.1f} s)\nreport: {run.report}")
    if acc["n_isolated"]:
        click.echo(f"against the truth, {acc['n_isolated']} isolated galaxies of 18-23 mag: "
                   f"{100 * acc['completeness']:.0f}% detected; dispersion (mag, q absolute; re, n relative; "
                   f"pa in degrees):")
        for method, name in (("cnn", "CNN"), ("ref", "refined fit")):
            disp = ", ".join(f"{k.removeprefix(method + '_')} {v['dispersion']:.3f}"
                             for k, v in acc["overall"].items() if k.startswith(method + "_"))
            if disp:
                click.echo(f"  {name}: {disp}")


def _message(exc: GalSurveyError) -> str:
    """The error's message with the library's argument names it quotes written as this command's options."""
    message = str(exc)
    for argument in exc.arguments:
        option = _OPTION_OF_ARGUMENT.get(argument)
        if option is not None:
            message = re.sub(rf"(?<![\w.-]){re.escape(argument)}(?![\w-])", option, message)
    return message


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``galsurvey`` console script; returns the exit status.

    Parameters
    ----------
    argv : list of str, optional
        The command-line arguments, without the program name (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        0 on success, the command's own status, 2 for a usage or galsurvey error (printed to
        stderr) or 130 if aborted.
    """
    try:
        # Outside standalone mode click returns (not raises) the status of ctx.exit(n) / Exit(n).
        status = cli.main(args=argv, prog_name="galsurvey", standalone_mode=False)
        if isinstance(status, int) and not isinstance(status, bool):
            return status
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except click.Abort:
        click.echo("galsurvey: aborted", err=True)
        return 130
    except click.ClickException as exc:
        click.echo(f"galsurvey: error: {exc.format_message()}", err=True)
        return 2
    except GalSurveyError as exc:
        click.echo(f"galsurvey: error: {_message(exc)}", err=True)
        return 2
    return 0


def run_main() -> None:
    """Console-script wrapper: exit with :func:`main`'s status."""
    sys.exit(main())


if __name__ == "__main__":
    run_main()
