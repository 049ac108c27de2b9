"""Task files (BDDL) and their fixed initial states, shipped as package data."""
