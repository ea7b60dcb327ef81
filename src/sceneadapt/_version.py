"""The package version, in a module of its own so that the command line and the adapter files can name it
without importing the package's API."""

__version__ = "0.1.0"
