"""Configuration: the one YAML loader and the typed models of every file the software reads."""
