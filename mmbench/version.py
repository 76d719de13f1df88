"""The package's version, in a module of its own: what records it (run folders, result rows,
reports) imports it from here, below everything else."""

__version__ = "0.1.0"
