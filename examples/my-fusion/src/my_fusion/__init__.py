"""An example mmbench plugin package: one fusion model and one corruption family.

Nothing here is imported by mmbench until a registry is first asked for a name; the entry
points in ``pyproject.toml`` say where each object lives.
"""

__version__ = "0.1.0"
