"""Agent spec files (TOML), shipped as package data; ``--agent NAME`` resolves here."""
