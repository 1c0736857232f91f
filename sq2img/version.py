"""The package version, in one place (the top-level package and the image records read it)."""

__version__ = "0.1.0"
