"""The version of chmpc (one place, read by the package, the CLI, reports and stores)."""

__version__ = "0.1.0"
