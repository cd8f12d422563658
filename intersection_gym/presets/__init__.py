"""The shipped reproduction presets (TOML files): ``quick`` and ``paper``; see docs/reproduction.md."""
