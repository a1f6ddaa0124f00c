"""The live view and the replay of recordings into rerun (the only users of rerun)."""
