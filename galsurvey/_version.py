"""The one place the galsurvey version is written."""

__version__ = "0.1.0"
