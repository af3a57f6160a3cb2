"""The desktop monitor: the only part of the project that imports Qt."""
