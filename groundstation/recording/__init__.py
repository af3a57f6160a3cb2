"""Recordings without Qt: the MCAP recorder, reading, replay, export and the headless commands."""
