"""Errors of the world loaders."""


class WorldSourceError(ValueError):
    """A map source that cannot be read: missing, of an unknown format, or malformed. The message says why."""


class SourceUnavailable(WorldSourceError):
    """An optional source whose package or data is not installed/configured (e.g. nuScenes)."""
