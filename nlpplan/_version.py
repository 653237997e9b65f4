"""The package version (a leaf: read by the CLI and the C export)."""

__version__ = "0.1.0"
