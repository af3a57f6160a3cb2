"""Shared fixtures. Qt is imported here so that a broken Qt install fails loudly instead of
silently skipping the GUI tests."""

import os

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

import PySide6.QtGui  # noqa: E402,F401  (fail loudly if Qt cannot load)
