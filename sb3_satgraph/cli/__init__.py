"""Command-line entry points (console scripts of setup.cfg)."""
