"""Configuration: the pipeline files, validation of every field, the YAML round trip."""

import dataclasses
from pathlib import Path

import pytest

from galsurvey.config import PipelineConfig, SersicPriors, TrainingConfig, config_from_dict, dump_config, load_config
from galsurvey.errors import ConfigError, InputError

PIPELINES = Path(__file__).resolve().parents[2] / "pipelines"


def test_default_pipeline_file_is_the_builtin_default():
    assert load_config(PIPELINES / "candels_f160w.yaml") == PipelineConfig()


def test_deep_pipeline_changes_only_the_depth():
    deep = load_config(PIPELINES / "candels_f160w_deep.yaml")
    assert deep.noise.depth_5sigma_ab == 27.7
    assert deep.replace(noise=PipelineConfig().noise) == PipelineConfig()


def test_dump_load_round_trip(tmp_path):
    config = PipelineConfig(sersic=dataclasses.replace(SersicPriors(), n_range=(0.5, 4.0), n_grid_size=0))
    path = tmp_path / "c.yaml"
    path.write_text(dump_config(config))
    assert load_config(path) == config


@pytest.mark.parametrize("n_range", [(0.2, 6.0), (0.5, 6.3), (3.0, 2.0)])
def test_sersic_n_outside_galsim_range_is_refused(n_range):
    with pytest.raises(ConfigError, match=r"sersic\.n_range.*GalSim renders Sérsic n only in \[0.3, 6.2\]"):
        SersicPriors(n_range=n_range)


@pytest.mark.parametrize("margin", [-1, 40, "4", True])
def test_refine_neighbour_margin_is_checked(margin):
    with pytest.raises(ConfigError, match=r"run\.refine_neighbour_margin_px.*0\.\.32 pixels"):
        config_from_dict({"run": {"refine_neighbour_margin_px": margin}})


def test_refine_bulge_disk_choice_is_checked():
    with pytest.raises(ConfigError, match=r"run\.refine_bulge_disk.*classified, all, none"):
        config_from_dict({"run": {"refine_bulge_disk": "yes"}})


def test_bad_yaml_value_names_file_and_field(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("sersic:\n  n_range: [0.1, 6.0]\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: sersic\.n_range"):
        load_config(path)


def test_unknown_field_suggests_the_right_one():
    with pytest.raises(ConfigError, match=r"noise\.depth_5sigma.*did you mean 'depth_5sigma_ab'"):
        config_from_dict({"noise": {"depth_5sigma": 27.0}})
    with pytest.raises(ConfigError, match=r"did you mean 'sersic'"):
        config_from_dict({"sersik": {}})


def test_unreadable_or_invalid_yaml(tmp_path):
    with pytest.raises(InputError, match="cannot read config"):
        load_config(tmp_path / "missing.yaml")
    bad = tmp_path / "broken.yaml"
    bad.write_text("sersic: [unclosed\n")
    with pytest.raises(InputError, match="is not valid YAML"):
        load_config(bad)


def test_configs_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        PipelineConfig().noise.depth_5sigma_ab = 20.0


def test_training_config_refuses_class_stores_for_the_sersic_task():
    with pytest.raises(ConfigError, match="class head"):
        TrainingConfig(class_train_stores=("stars",), class_val_stores=("stars_val",))
    with pytest.raises(ConfigError, match="validation stores"):
        TrainingConfig(task="bulge_disk", class_train_stores=("stars",))


def test_training_config_checks_the_class_bt_range():
    assert TrainingConfig(task="survey", architecture="conditioned_galnet", class_bt_range=(0.2, 0.8))
    for bad in ((0.8, 0.2), (0.0, 1.5), (0.2,), ("a", 1.0)):
        with pytest.raises(ConfigError, match="0 <= lo < hi <= 1"):
            TrainingConfig(task="survey", architecture="conditioned_galnet", class_bt_range=bad)
    with pytest.raises(ConfigError, match="only the survey task"):
        TrainingConfig(task="bulge_disk", class_bt_range=(0.2, 0.8))


def test_training_config_takes_every_psf_radii_method_the_networks_know():
    from galsurvey.config.training import _PSF_RADII_METHODS
    from galsurvey.nets.conditions import PSF_RADII_METHODS

    assert _PSF_RADII_METHODS == PSF_RADII_METHODS  # the config layer's copy (it imports no network code)
    for method in ("", *PSF_RADII_METHODS):
        assert TrainingConfig(psf_radii=method).psf_radii == method
    with pytest.raises(ConfigError, match="apertures, pixel_shells"):
        TrainingConfig(psf_radii="circles")
