"""The one YAML loader of galsurvey's configuration files, and their YAML form.

``load_config(path)`` reads a pipeline file (``pipelines/*.yaml``), ``dump_config(config)``
writes one back, and the two round-trip; ``load_training_config`` reads the ``training:``
section of a training file. Reading, parsing and field errors are reported the same way
for both (:class:`~galsurvey.errors.InputError`, :class:`~galsurvey.errors.ConfigError`).
"""

from __future__ import annotations

import dataclasses
import difflib
from pathlib import Path

import yaml

from ..errors import ConfigError, InputError
from .survey import PipelineConfig
from .training import TrainingConfig

__all__ = ["config_from_dict", "dump_config", "load_config", "load_training_config", "load_training_pipeline"]

#: Fields that changed their meaning under a new name: what to write instead.
RENAMED = {
    "detection.threshold_sigma": "it was in units of the per-pixel rms; write detection.threshold_smoothed_sigma, in "
                                 "units of the smoothed image's noise (1.5 then is 3.66 on CANDELS-like noise; "
                                 "add smoothed_noise_ratio: 1.0 to keep per-pixel units)",
}


def _is_float_field(f: dataclasses.Field) -> bool:
    """A float field, or an optional one (``float | None``, default None)."""
    return isinstance(f.default, float) or f.type in ("float | None", "Optional[float]")


def _build_section(cls, section: str, values) -> object:
    if values is None:
        return cls()
    if not isinstance(values, dict):
        raise ConfigError(section, values, "expected a mapping of field: value")
    names = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in values.items():
        if f"{section}.{key}" in RENAMED:
            raise ConfigError(f"{section}.{key}", value, f"renamed field: {RENAMED[f'{section}.{key}']}")
        if key not in names:
            close = difflib.get_close_matches(str(key), names, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else f"; known fields: {', '.join(names)}"
            raise ConfigError(f"{section}.{key}", value, f"unknown field{hint}")
        if isinstance(value, list):
            value = tuple(value)
        # YAML writes 2.0 as 2.0 but users write 2; accept ints for float fields.
        if _is_float_field(names[key]) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        kwargs[key] = value
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise ConfigError(section, values, str(exc)) from None


def config_from_dict(data: dict) -> PipelineConfig:
    """Build a :class:`PipelineConfig` from a nested dict; unknown sections are refused.

    Parameters
    ----------
    data : dict or None
        ``{section: {field: value}}`` as in a pipeline YAML file; None or a missing section gives its defaults.

    Raises
    ------
    ConfigError
        If ``data`` is not a mapping, or a section or field is unknown or out of range.
    """
    sections = {f.name: f for f in dataclasses.fields(PipelineConfig)}
    data = data or {}
    if not isinstance(data, dict):
        raise ConfigError("<top level>", data, "expected a mapping of section: fields")
    kwargs = {}
    for key, values in data.items():
        if key not in sections:
            close = difflib.get_close_matches(str(key), sections, n=1)
            hint = f"did you mean {close[0]!r}?" if close else f"known sections: {', '.join(sections)}"
            raise ConfigError(key, "...", f"unknown section; {hint}")
        kwargs[key] = _build_section(sections[key].default_factory, key, values)
    return PipelineConfig(**kwargs)


def load_config(path: str | Path | None = None) -> PipelineConfig:
    """Read a pipeline YAML file; ``None`` gives the built-in defaults (CANDELS-Wide F160W).

    Parameters
    ----------
    path : path-like, optional
        The pipeline YAML file (e.g. ``pipelines/*.yaml``).

    Raises
    ------
    InputError
        If the file cannot be read or is not YAML.
    ConfigError
        If a field is unknown or out of range.
    """
    if path is None:
        return PipelineConfig()
    path = Path(path)
    data = _read_yaml(path, "config")
    try:
        return config_from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc.field}", exc.value, str(exc).split(": ", 1)[1]) from None


def _read_yaml(path: Path, what: str):
    """The parsed content of a YAML file (``what`` names it in errors: "config", "training config").

    Raises
    ------
    InputError
        If the file cannot be read or is not YAML.
    """
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"cannot read {what} {path}: {exc.strerror}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InputError(f"{what} {path} is not valid YAML: {str(exc).splitlines()[0]}") from None


class _Dumper(yaml.SafeDumper):
    """Block-style mappings, flow-style ``[min, max]`` lists."""


_Dumper.add_representer(list, lambda d, v: d.represent_sequence("tag:yaml.org,2002:seq", v, flow_style=True))


def dump_config(config: PipelineConfig) -> str:
    """YAML text of a configuration; ``load_config`` of it gives the same object back.

    Parameters
    ----------
    config : PipelineConfig
        The configuration to write.
    """
    return yaml.dump(config.to_dict(), Dumper=_Dumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True)


def load_training_config(path: str | Path) -> tuple[TrainingConfig, Path]:
    """Read the ``training:`` section of a YAML file; returns it and the file's directory.

    The file may also hold pipeline sections (instrument, noise, priors, conditions): what a ``survey``
    task simulates its training sets with (:func:`load_training_pipeline`).

    Parameters
    ----------
    path : path-like
        A YAML file with a ``training:`` section.

    Returns
    -------
    TrainingConfig
        The section (its defaults if empty).
    Path
        The file's directory (relative paths of the section are read from there).

    Raises
    ------
    InputError, ConfigError
        As :func:`load_config`.
    """
    path = Path(path)
    data = _training_file(path)
    load_training_pipeline(path)  # the other sections are checked too
    return _build_section(TrainingConfig, "training", data.get("training")), path.parent


def _training_file(path: Path) -> dict:
    data = _read_yaml(path, "training config") or {}
    if not isinstance(data, dict) or "training" not in data:
        raise ConfigError(f"{path}", sorted(data) if isinstance(data, dict) else data,
                          "expected a 'training:' section (and optionally pipeline sections)")
    return data


def load_training_pipeline(path: str | Path) -> PipelineConfig:
    """The pipeline sections of a training file (instrument, noise, priors, conditions; defaults where absent).

    Parameters
    ----------
    path : path-like
        A YAML file with a ``training:`` section.

    Raises
    ------
    InputError, ConfigError
        As :func:`load_config`.
    """
    path = Path(path)
    data = {k: v for k, v in _training_file(path).items() if k != "training"}
    try:
        return config_from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc.field}", exc.value, str(exc).split(": ", 1)[1]) from None
