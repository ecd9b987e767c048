"""Configuration: TOML reading and checks, and experiments loaded from TOML files."""
