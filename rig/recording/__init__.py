"""Recordings (MCAP): the format, the writer, the reader, recovery, export and replay onto a
bus. Imports neither the run engine nor rerun."""
