"""The package version, in one place (``wmrjax.__version__``)."""

__version__ = "0.1.0"
