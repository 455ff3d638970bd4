"""The one version source: the installed distribution's metadata (``pyproject.toml``)."""

from importlib.metadata import version

__all__ = [
    "__version__",
]

__version__ = version("kneebrace")
